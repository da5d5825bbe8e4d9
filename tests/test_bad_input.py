"""Bad input exits 2 with one line naming what is wrong (issue 12: items 8-10 and the weak cases)."""

import os

import pytest

from evesc import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(ROOT, "scenarios", "sine_with_dwell.toml")


def refused(capsys, *args) -> str:
    code = cli.main(list(args))
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("evesc: error: ")
    return err


@pytest.mark.parametrize("mode", ["mono", "cosim"])
@pytest.mark.parametrize("duration, step", [(0.05, 0.1), (1.0, 0.0007), (1e-300, 0.001)])
def test_a_step_that_does_not_divide_the_duration_is_refused_in_both_modes(capsys, tmp_path, mode, duration, step):
    err = refused(capsys, "run", SCENARIO, "--mode", mode, "--set", f"duration={duration}", "--step", str(step),
                  "--out", str(tmp_path))
    assert err.endswith(f"cosim.step: the duration {duration!r} s is not a whole number of steps of {step!r} s")
    assert not (tmp_path / "summary.json").exists()
