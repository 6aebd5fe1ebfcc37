"""Text that can leave the process (gazed/text.py)."""

from __future__ import annotations

from typing import Any

import pytest

from gazed.text import MAX_DEPTH, MAX_KEY_SHOWN, encodable, refusal, unencodable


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


@pytest.mark.parametrize(
    ("value", "where"),
    [
        ({"a\nb": "\ud800"}, "'a\\nb'"),
        ({"k" * 5000: ["\ud800"]}, "'" + "k" * (MAX_KEY_SHOWN - 4) + "...[0]"),
        ({"ok": {"\x1b[2J": "\ud800"}}, "ok.'\\x1b[2J'"),
        ({3: "\ud800"}, "3"),
    ],
)
def test_a_key_that_is_not_a_short_plain_name_is_quoted_in_one_short_line(
    value: Any, where: str
) -> None:
    # The key is the client's text: a newline in it made the refusal two lines, and a
    # long one made it as long as the request (the request fuzz of issue 22 found it).
    assert unencodable(value) == where
    assert "\n" not in refusal(where)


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
