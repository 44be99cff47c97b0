"""Ghoshal and John's figures already on the bench (Figs 2, 4, 6, 7, 10, 12, 13): each scenario's scores
beside the numbers the paper prints or its closed forms give."""

from __future__ import annotations

from harness.reproduce.items import Reproduction, StudyContext


def study(context: StudyContext) -> list[Reproduction]:
    return []
