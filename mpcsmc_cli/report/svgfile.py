"""A figure's SVG as a file of its own and as the ``<svg>`` element inside the report's HTML.

The HTML holds each figure inline, without the XML prolog and the namespace declarations an
``<svg>`` inside HTML implies; ``figures/*.svg`` and the PDF's images are the same element as a
standalone file. :mod:`mpcsmc_cli.report.render` writes them, :mod:`mpcsmc_cli.report.reuse` reads
an earlier render's files back.
"""

_SVG_PROLOG = '<?xml version="1.0" encoding="utf-8" standalone="no"?>\n'
_SVG_HEAD = '<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink"'


def inline_svg(standalone: str) -> str:
    """The inline ``<svg>`` element of a standalone SVG file written by :func:`standalone_svg` (its inverse)."""
    if not standalone.startswith(_SVG_PROLOG + _SVG_HEAD):
        raise ValueError("not a standalone figure of this report")
    return standalone[len(_SVG_PROLOG):].replace(_SVG_HEAD, "<svg", 1)


def standalone_svg(inline_svg: str) -> str:
    """An inline ``<svg>`` element as a standalone SVG file."""
    return _SVG_PROLOG + inline_svg.replace("<svg", _SVG_HEAD, 1)
