"""The front ends' files: a value filled in is escaped for where it stands, a placeholder
where no escape is safe is refused, and both front ends' pages have no value left unfilled."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from aiohttp import web

from gazed.service.web.front_end import FrontEnd, js_string

HOSTILE = "</script><script>alert(1)</script>\"'&<!-- \u2028\\"


def test_a_value_in_a_script_stays_inside_its_string() -> None:
    button = FrontEnd("tablet").template("button.html").fill(key=HOSTILE, page=HOSTILE)
    assert button.count("<script>") == 1
    assert button.count("</script>") == 1
    assert "<!--" not in button
    posted = re.search(r'r\.open\("POST", "(.*)", true\)', button)
    assert posted is not None
    assert json.loads(f'"{posted[1]}"') == f"/{HOSTILE}/button"  # JavaScript reads it back


def test_a_value_in_html_stays_inside_its_attribute() -> None:
    page = FrontEnd("tablet").template("wrap.html").fill(url='x"><script>alert(1)</script>')
    assert "<script>" not in page
    assert 'src="x&quot;&gt;&lt;script&gt;alert(1)&lt;/script&gt;"' in page


@pytest.mark.parametrize("value", ["", "plain", HOSTILE, "\x00\x1f\ud7ff", "é 漢字 🙂"])
def test_js_string_is_read_back_as_written(value: str) -> None:
    assert json.loads(f'"{js_string(value)}"') == value
    assert not set(js_string(value)) & set("<>&\n\u2028")


@pytest.mark.parametrize(
    "script",
    ["var key = {{key}};\n", "var a = 'x{{key}}';\n", 'var a = "\\"" + {{key}};\n'],
)
def test_a_script_value_outside_a_double_quoted_string_is_refused(
    tmp_path: Path, script: str
) -> None:
    (tmp_path / "page.js").write_text(script)
    (tmp_path / "page.html").write_text("<script>{{include page.js}}</script>")
    with pytest.raises(ValueError, match=r"static/t/page\.js: \{\{key\}\} stands outside"):
        FrontEnd("t", folder=tmp_path).template("page.html")


def test_a_template_names_every_value_it_needs(tmp_path: Path) -> None:
    (tmp_path / "page.js").write_text('var a = "{{a}}";\n')
    (tmp_path / "page.html").write_text('<p title="{{b}}"><script>{{include page.js}}</script>')
    template = FrontEnd("t", folder=tmp_path).template("page.html")
    assert template.fill(a="1", b="2") == '<p title="2"><script>var a = "1";\n</script>'
    with pytest.raises(ValueError, match=r"needs the values \['a', 'b'\], got \['a'\]"):
        template.fill(a="1")


@pytest.mark.parametrize(
    ("name", "page", "values"),
    [
        ("tablet", "tablet.html", {"key": "k"}),
        ("tablet", "target.html", {"say": "look at the dot"}),
        ("tablet", "look.html", {"say": "look at my face"}),
        ("tablet", "check.html", {}),
        ("tablet", "wrap.html", {"url": "https://example.org/"}),
        ("tablet", "button.html", {"key": "k", "page": 1}),
        ("console", "console.html", {}),
    ],
)
def test_every_page_fills_to_no_placeholder(
    name: str, page: str, values: dict[str, object]
) -> None:
    text = FrontEnd(name).template(page).fill(**values)
    assert "{{" not in text
    assert text.count("<script") == text.count("</script>")


def test_an_asset_not_named_is_not_served() -> None:
    files = FrontEnd("console", assets=("console.js",))
    assert files.asset("console.js").content_type == "application/javascript"
    with pytest.raises(web.HTTPNotFound):
        files.asset("console.html")
