"""Citations in the book's own style: ``{cite:p}`key``` reads "(Peng et al., 2019)" and
``{cite:t}`key``` "Peng et al. (2019)", as the chapters wrote them by hand before the citations came
from ``references.bib``. sphinxcontrib-bibtex's ``author_year`` style with round brackets instead of
square ones, registered as ``author_year_round`` (``bibtex_reference_style`` in ``_config.yml``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sphinxcontrib.bibtex.plugin
from sphinxcontrib.bibtex.style.referencing import BracketStyle
from sphinxcontrib.bibtex.style.referencing.author_year import AuthorYearReferenceStyle

STYLE = "author_year_round"


def _round() -> BracketStyle:
    return BracketStyle(left="(", right=")")


@dataclass
class RoundAuthorYearStyle(AuthorYearReferenceStyle):
    """Author-year references in round brackets."""

    bracket_parenthetical: BracketStyle = field(default_factory=_round)
    bracket_textual: BracketStyle = field(default_factory=_round)
    bracket_author: BracketStyle = field(default_factory=_round)
    bracket_label: BracketStyle = field(default_factory=_round)
    bracket_year: BracketStyle = field(default_factory=_round)


def setup(app):
    # force: a second build in the same process registers the same class again
    sphinxcontrib.bibtex.plugin.register_plugin("sphinxcontrib.bibtex.style.referencing", STYLE,
                                                RoundAuthorYearStyle, force=True)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
