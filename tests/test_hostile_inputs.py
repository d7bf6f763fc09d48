"""Hostile input, generated (:mod:`anchorhoi_sim.bench.hostile`): every command, every input file kind,
one bad input at a time. The promise: exit status 2, one stderr line, no traceback, nothing written, the
valid inputs untouched. The cases run in this process through ``anchorhoi_sim.cli.main``."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from anchorhoi_sim.bench.hostile import check_outcome, generate_cases, run_case, snapshot


@pytest.fixture()
def kit(hostile_kit):
    return hostile_kit


def test_generated_hostile_inputs_are_one_line_errors_with_nothing_written(kit, tmp_path, monkeypatch):
    monkeypatch.setenv("ANCHORHOI_WORKERS", "0")
    kit_before = kit.tree()
    cases = generate_cases(kit)
    assert len(cases) >= 1000
    failures = []
    for i, case in enumerate(cases):
        d = tmp_path / f"c{i}"
        d.mkdir()
        argv = case.argv(d)
        before = snapshot(d)
        outcome = run_case(argv)
        problems = check_outcome(outcome, before, snapshot(d), case.named(argv, d))
        if problems:
            failures.append(f"{case.name}: {'; '.join(problems)}")
        shutil.rmtree(d, ignore_errors=True)
    assert kit.tree() == kit_before, "a valid input of the kit was changed"
    assert not [p for p in Path(tmp_path).rglob("*") if ".partial-" in p.name or ".old-" in p.name]
    assert not failures, f"{len(failures)} of {len(cases)} cases broke the promise:\n" + "\n".join(failures[:60])
