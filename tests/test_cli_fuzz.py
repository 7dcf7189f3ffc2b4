"""Fuzzing every CLI's arguments and damaged datasets (issue 37 item 9): no case may be broken.

The cases come from ``tests/cli_fuzz.py`` (seeded: the same cases every run). ``make test`` runs a
fixed sample: :data:`CI_PER_COMMAND` argument cases of each command, :data:`CI_DAMAGES` damaged
datasets given to the commands, and every damage given to the loader; ``-m slow`` runs every case of
both batteries. A known failure (a case broken for a reason fixed elsewhere) is a strict xfail: it
fails the test the day it passes, so the mark goes with the fix.
"""

from __future__ import annotations

import pytest

from demogen_gym.cli.args import COMMANDS
from tests import cli_fuzz
from tests.cli_fuzz import Case, Outcome, classify

CI_SEED = 0
CI_PER_COMMAND = 2
CI_DAMAGES = 6
CI_CASES = [
    *cli_fuzz.cli_cases(CI_SEED, CI_PER_COMMAND),
    *cli_fuzz.damage_cases(CI_SEED, CI_DAMAGES, readers=[r for r in cli_fuzz.READERS if r != "load"]),
    *cli_fuzz.load_cases(CI_SEED),
]


def _param(case: Case):  # noqa: ANN202
    marks = [pytest.mark.xfail(strict=True, reason=case.known)] if case.known else []
    return pytest.param(case, id=f"{case.battery}:{case.id}", marks=marks)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict[tuple[str, str], Outcome]:
    """Every CI case run once (the scripts two at a time): ``(battery, id) -> outcome``."""
    tmp = tmp_path_factory.mktemp("fuzz")
    paths = cli_fuzz.build_inputs(tmp, CI_CASES)
    return {(o.case.battery, o.case.id): o for o in cli_fuzz.run_cases(CI_CASES, paths, tmp / "cases", timeout=90)}


def judge(outcome: Outcome) -> None:
    """Pass a clean case, fail a broken one; a known failure found by what the damage hit is a strict xfail too."""
    if outcome.verdict == "n/a":
        pytest.skip(outcome.reason)
    known = outcome.case.known or cli_fuzz.known_damage(outcome)
    if known and not outcome.case.known:  # found at run time (the damage's target): strict by hand
        if outcome.verdict == "clean":
            pytest.fail(f"[XPASS(strict)] a known failure is clean now; drop it from KNOWN_DAMAGE: {known}")
        pytest.xfail(known)
    assert outcome.verdict == "clean", outcome.describe() + "\n" + outcome.stderr_tail


@pytest.mark.parametrize("case", [_param(c) for c in CI_CASES])
def test_fuzz_case_is_clean(outcomes, case):
    judge(outcomes[(case.battery, case.id)])


@pytest.mark.slow
def test_every_case_of_both_batteries_is_clean_but_the_known(tmp_path):
    cases = [*cli_fuzz.cli_cases(CI_SEED, None), *cli_fuzz.damage_cases(CI_SEED, None)]
    paths = cli_fuzz.build_inputs(tmp_path, cases)
    results = cli_fuzz.run_cases(cases, paths, tmp_path / "cases", timeout=120)
    broken = [o for o in results if o.verdict == "broken" and not (o.case.known or cli_fuzz.known_damage(o))]
    fixed = [o for o in results if o.verdict == "clean" and (o.case.known or cli_fuzz.known_damage(o))]
    assert not broken, "\n".join(o.describe() for o in broken)
    assert not fixed, "known failures that are clean now: " + ", ".join(o.case.id for o in fixed)


# --- the fuzzer itself -----------------------------------------------------------------------


def test_every_command_has_cases_and_the_draw_is_seeded_and_bounded():
    assert set(cli_fuzz.SPECS) == set(COMMANDS)  # a new command needs its options described
    a, b = cli_fuzz.cli_cases(3, 4), cli_fuzz.cli_cases(3, 4)
    assert a == b and len(a) == 4 * len(COMMANDS) and len({c.id for c in a}) == len(a)
    assert a != cli_fuzz.cli_cases(4, 4)
    assert cli_fuzz.damage_cases(1, 5) == cli_fuzz.damage_cases(1, 5) and len(cli_fuzz.damage_cases(1, 5)) == 5
    every = cli_fuzz.all_cli_cases()
    for command, cases in every.items():
        labels = {c.id.split(":", 1)[1] for c in cases}
        assert {"unknown-flag", "no-arguments"} <= labels, command
        flags = {opt.flag for opt in cli_fuzz.SPECS[command] if opt.required}
        assert {f"{flag}=dropped" for flag in flags} <= labels, command


CASE = Case("cli", "x:--seed=text", "x", ("--seed", "abc"), True, ("--seed", "abc"))


@pytest.mark.parametrize(
    ("status", "stderr", "changed", "verdict", "reason"),
    [
        (2, "usage: x\nx.py: error: argument --seed: invalid int value: 'abc'\n", [], "clean", "one error line"),
        (1, "error: /data/d.zarr: key 'abc' is bad\n", [], "clean", "one error line"),
        (1, "Traceback (most recent call last):\n  ...\nValueError: abc\n", [], "broken", "traceback"),
        (0, "", [], "broken", "accepted (exit 0)"),
        (1, "error: something else went wrong\n", [], "broken", "the error names none of ['--seed', 'abc']"),
        (1, "error: --seed abc\nand a second line\n", [], "broken", "last line is not an error line"),
        (1, "error: --seed abc\n", ["out.zarr appeared"], "broken", "failed but wrote: out.zarr appeared"),
        (1, "", [], "broken", "failed without a message"),
        (3, "error: --seed\n", [], "broken", "exit status 3"),
        (-11, "", [], "broken", "killed by SIGSEGV"),
        (None, "", [], "broken", "timeout"),
    ],
)
def test_the_verdicts(status, stderr, changed, verdict, reason):
    assert classify(CASE, status, stderr, CASE.names, changed) == (verdict, reason)


def test_a_valid_case_may_exit_0_but_not_with_an_error_line():
    ok = Case("cli", "x:help", "x", ("--help",), False)
    assert classify(ok, 0, "progress 100%|###|\r\n", (), []) == ("clean", "ran (valid)")
    assert classify(ok, 0, "error: could not write\n", (), []) == ("broken", "exit 0 with an error on stderr")
