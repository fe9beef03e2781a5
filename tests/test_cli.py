"""The dispatcher's shared option parsing."""

from __future__ import annotations

import pytest

from mrest.cli import UserError, parse_stage_values


def test_parse_stage_values_reads_assignments_and_names_bad_items():
    positive = lambda v: v > 0  # noqa: E731
    assert parse_stage_values(["fast=200", "mid=20.5"], "--rate", "STAGE=HZ", positive) == {
        "fast": 200.0, "mid": 20.5}
    for bad in ("fast", "=5", "fast=abc", "fast=0"):
        with pytest.raises(UserError, match=rf"--rate '{bad}': expected STAGE=HZ"):
            parse_stage_values([bad], "--rate", "STAGE=HZ", positive)
