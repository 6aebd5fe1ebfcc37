"""Text that can leave the process (gazed/text.py)."""

from __future__ import annotations

from typing import Any

import pytest

from gazed.text import MAX_DEPTH, encodable, refusal, unencodable


def test_text_with_a_lone_surrogate_is_not_encodable() -> None:
    assert encodable("pépé 読む")
    assert not encodable("a\ud800b")
    assert not encodable("\udcff")  # what argv makes of the byte 0xff


@pytest.mark.parametrize(
    ("value", "where"),
    [
        ({"participant": "\ud800"}, "participant"),
        ({"note": [["ok", "\udfff"]]}, "note[0][1]"),
        ({"a": {"b": {"c": "\ud800"}}}, "a.b.c"),
        ({"\ud800": 1}, "a key"),
        ({"a": {"\ud800": 1}}, "a key in a"),
        ("\ud800", "the text"),
    ],
)
def test_the_first_unencodable_string_is_named_by_its_field(value: Any, where: str) -> None:
    assert unencodable(value) == where
    assert refusal(where).startswith(f"{where}: not UTF-8 text")


def test_encodable_values_and_other_types_pass() -> None:
    assert unencodable({"participant": "p01", "n": 3, "x": None, "l": [1.5, "ü"]}) is None


def test_a_deep_value_is_walked_without_recursion_to_its_bound() -> None:
    deep: Any = "\ud800"
    for _ in range(100_000):
        deep = [deep]
    assert unencodable(deep) is None  # beyond MAX_DEPTH: bounded elsewhere, never a crash
    shallow: Any = "\ud800"
    for _ in range(MAX_DEPTH):
        shallow = [shallow]
    assert unencodable(shallow) == "[0]" * MAX_DEPTH
