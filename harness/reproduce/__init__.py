"""``hil reproduce``: every table and figure of both papers on the bench, on one page.

Each study is a module of this package with a function ``study(context)`` (:mod:`harness.reproduce.items`)
that runs what it needs and returns its :class:`~harness.reproduce.items.Reproduction`\\ s; :mod:`.runner`
runs them in :data:`STUDIES`' order and :mod:`.page` writes ``reproduce.html`` and ``reproduce.md``.
"""

#: The studies, in the page's order (a module name of this package each).
STUDIES = (
    "espina_tuning",
    "espina_tables",
    "espina_fits",
    "espina_figures",
    "espina_foc",
    "espina_robustness",
    "espina_sampling",
    "ghoshal_figures",
)
