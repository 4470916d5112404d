"""figure_svg edits matplotlib's SVG as a tree (xml.etree), not as text.

What it must give: an inline ``<svg>`` without fixed width/height, metadata or
namespace declarations, with the report's class/id/ARIA attributes; every id
prefixed with the figure's id and every reference (url(#..), xlink:href) to an
id of the same figure; the figure's own text untouched, even text that looks
like markup (the regular expressions it replaces rewrote a label reading
``url(#x)`` or ``id="a"``); and a standalone file that parses as SVG.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import pytest

from mpcsmc_cli.report import figures as F
from mpcsmc_cli.report.svgfile import standalone_svg

SVG = "{http://www.w3.org/2000/svg}"
XLINK_HREF = "{http://www.w3.org/1999/xlink}href"
LABEL = 'url(#x) id="a" href="#b" <tag> & more'


def a_figure_svg(fig_id: str) -> str:
    """A small figure in the report's style (text as <text>), with markers (<use xlink:href>) and clip paths."""
    plt = F._plt()
    with plt.rc_context(F.STYLE):
        fig, ax = plt.subplots(figsize=(3, 2))
        ax.plot([0, 1, 2], [0, 1, 0], marker="o", label=LABEL)
        ax.set_title(LABEL)
        ax.legend()
        return F.figure_svg(fig, fig_id)


@pytest.fixture(scope="module")
def svgs():
    return a_figure_svg("one"), a_figure_svg("two")


def parsed(svg: str) -> ET.Element:
    return ET.fromstring(standalone_svg(svg).encode("utf-8"))


def test_the_root_is_sized_by_css_and_labelled(svgs):
    svg = svgs[0]
    assert svg.startswith("<svg ") and svg.rstrip().endswith("</svg>")
    head = svg[:svg.index(">")]
    assert "width=" not in head and "height=" not in head and "viewBox=" in head
    assert "xmlns" not in svg  # implied for <svg> inside HTML; standalone_svg adds them
    root = parsed(svg)
    assert root.tag == f"{SVG}svg"
    assert {k: root.get(k) for k in ("class", "id", "role", "aria-labelledby")} == {
        "class": "figure-svg", "id": "svg-one", "role": "img", "aria-labelledby": "title-one"}
    assert root.find(f"{SVG}metadata") is None and "<metadata" not in svg


def test_ids_are_prefixed_and_every_reference_resolves_within_the_figure(svgs):
    one, two = (parsed(s) for s in svgs)
    ids = [el.get("id") for el in one.iter() if el.get("id")]
    assert len(ids) == len(set(ids)) > 5
    assert all(i.startswith("one-") for i in ids if i != "svg-one")
    refs = [m for el in one.iter() for v in el.attrib.values() for m in re.findall(r"url\(#([^)]+)\)", v)]
    refs += [el.get(XLINK_HREF)[1:] for el in one.iter() if el.get(XLINK_HREF)]
    assert refs and set(refs) <= set(ids)
    # two figures of equal geometry share no id (no clip path of one is drawn in the other)
    assert not {i for i in ids} & {el.get("id") for el in two.iter() if el.get("id")}


def test_the_figures_text_is_left_as_it_is(svgs):
    texts = ["".join(el.itertext()) for el in parsed(svgs[0]).iter(f"{SVG}text")]
    assert texts.count(LABEL) == 2  # the title and the legend entry, not rewritten
