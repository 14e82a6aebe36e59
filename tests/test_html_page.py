"""The shared HTML pieces of both reports: data is escaped, numbers formatted one way."""

from __future__ import annotations

import numpy as np

from ddrobot.html_page import fmt, page, table, text


def test_text_from_data_is_escaped_in_tables_and_titles() -> None:
    html = page("a <b> & c", [table([text("x<y")], [[text("<script>")]])])
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert "<title>a &lt;b&gt; &amp; c</title>" in html and "x&lt;y" in html


def test_numbers_one_format() -> None:
    assert fmt(None) == fmt(float("nan")) == "—"
    assert (fmt(True), fmt(False)) == ("yes", "no")
    assert fmt(262144) == fmt(np.int64(262144)) == "262144"  # counts stay whole
    assert fmt(0.000123456, digits=3) == "0.000123" and fmt(1.5e-3, scale=1e3) == "1.5"
    assert fmt([1.23456, None], digits=2) == "1.2, —" and fmt("16384") == "16384"
