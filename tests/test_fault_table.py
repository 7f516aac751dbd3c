"""docs/reliability.md's faults table names only tests that exist (with their slow marks) and is up to date."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import faults_table  # noqa: E402


def test_every_fault_row_names_existing_tests():
    assert faults_table.missing_tests() == []


def test_a_row_naming_a_missing_test_is_reported(monkeypatch):
    from fault_cases import Fault

    bad = Fault("x", "y", "z", "w", ("tests/test_watch.py::test_that_does_not_exist", "tests/nope.py::test_a",
                                     "tests/test_watch.py::test_a_broken_link_is_said_once_over_many_polls (slow)"))
    monkeypatch.setattr(faults_table, "FAULTS", [bad])
    assert faults_table.missing_tests() == [
        "tests/test_watch.py::test_that_does_not_exist: no test test_that_does_not_exist in tests/test_watch.py",
        "tests/nope.py::test_a: no file tests/nope.py",
        "tests/test_watch.py::test_a_broken_link_is_said_once_over_many_polls (slow): the slow mark and the table disagree"]


def test_the_committed_table_is_current():
    text = faults_table.DOC.read_text()
    assert faults_table.with_table(text) == text, "run python scripts/faults_table.py"
