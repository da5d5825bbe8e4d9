"""Output files: a target that is not a regular file is refused, temp files are
never predictable or followed, a failure leaves nothing behind, an output directory has one writer at a time.
Run as root in CI: no real device node is touched (a FIFO stands for one, ENOSPC is injected)."""

import errno
import json
import os
import stat
import subprocess
import sys
import textwrap

import pytest

from evesc import cli
from evesc.fmi.build import build_fmus
from evesc.support import outputs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(ROOT, "scenarios", "sine_with_dwell.toml")
MONO_RUN = ["run", SCENARIO, "--mode", "mono", "--set", "duration=0.05"]


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    build_fmus(dest)
    return dest


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".part" in p.name)


def test_ssp_refuses_a_fifo_and_leaves_it_as_it_was(fmu_dir, tmp_path, capsys):
    fifo = tmp_path / "device"
    os.mkfifo(fifo)
    assert cli.main(["ssp", SCENARIO, "--fmu-dir", str(fmu_dir), "--out", str(fifo)]) == 2
    assert f"{fifo}: is a FIFO, not a regular file: refusing to replace it" in capsys.readouterr().err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert leftovers(tmp_path) == []


def test_ssp_refuses_a_directory_and_leaves_no_part_file(fmu_dir, tmp_path, capsys):
    target = tmp_path / "folder"
    target.mkdir()
    assert cli.main(["ssp", SCENARIO, "--fmu-dir", str(fmu_dir), "--out", str(target)]) == 2
    assert "is a directory, not a regular file" in capsys.readouterr().err
    assert leftovers(tmp_path) == []


def test_ssp_never_follows_a_planted_part_symlink(fmu_dir, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "loop.ssp"
    (tmp_path / ".loop.ssp.part").symlink_to(victim)   # a predictable temp name beside the target
    assert cli.main(["ssp", SCENARIO, "--fmu-dir", str(fmu_dir), "--out", str(out)]) == 0
    assert victim.read_text() == "precious"
    assert out.stat().st_size > 0 and stat.S_ISREG(os.lstat(out).st_mode)


def test_a_symlinked_result_file_is_refused_not_followed(tmp_path, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").symlink_to(victim)
    assert cli.main([*MONO_RUN, "--out", str(out)]) == 2
    assert "summary.json: is a symbolic link, not a regular file" in capsys.readouterr().err
    assert victim.read_text() == "precious"
    assert leftovers(out) == []


def _wrap_output_files(monkeypatch, before_write):
    """Every file the output writer opens calls before_write(data) ahead of each write (to inject a fault)."""
    class Wrapped:
        def __init__(self, handle):
            self.handle = handle
        def write(self, data):
            before_write(data)
            return self.handle.write(data)
        def __getattr__(self, name):
            return getattr(self.handle, name)
        def __enter__(self):
            return self
        def __exit__(self, *exc):
            self.handle.close()
    real_open = outputs._open
    monkeypatch.setattr(outputs, "_open", lambda fd, binary: Wrapped(real_open(fd, binary)))


def test_a_full_disk_names_the_file_and_leaves_no_temp(tmp_path, monkeypatch, capsys):
    def full(data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    _wrap_output_files(monkeypatch, full)
    out = tmp_path / "run"
    assert cli.main([*MONO_RUN, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("evesc: error: ") and err.endswith(": cannot write (No space left on device)")
    assert str(out) in err and len(err.splitlines()) == 1
    assert leftovers(out) == []


def test_results_and_plots_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        assert cli.main([*MONO_RUN, "--out", str(tmp_path / "run")]) == 0
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "run").iterdir() if not p.name.startswith(".")}
    assert modes and set(modes.values()) == {0o640}, modes


def test_an_empty_out_is_refused(capsys):
    assert cli.main([*MONO_RUN, "--out", ""]) == 2
    assert "--out: an empty path" in capsys.readouterr().err


def test_a_second_writer_into_one_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "shared"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import sys
        from evesc.support.outputs import lock_output_dir
        lock_output_dir(sys.argv[1])
        print("locked", flush=True)
        sys.stdin.read()
    """), str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert cli.main([*MONO_RUN, "--out", str(out)]) == 2
        assert f"{out}: another evesc command is writing there now" in capsys.readouterr().err
        assert not (out / "summary.json").exists()
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    assert cli.main([*MONO_RUN, "--out", str(out)]) == 0   # free again once the first one is done


def test_a_report_md_evesc_did_not_write_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "report.md").write_text("# my own notes\n")
    assert cli.main([*MONO_RUN, "--out", str(out)]) == 2
    assert "report.md: not a report evesc wrote; refusing to overwrite it" in capsys.readouterr().err
    assert (out / "report.md").read_text() == "# my own notes\n"
    assert cli.main([*MONO_RUN, "--out", str(tmp_path / "run")]) == 0
    assert cli.main([*MONO_RUN, "--out", str(tmp_path / "run")]) == 0   # its own report is rewritten


def test_a_single_run_and_an_esc_comparison_never_share_a_directory(tmp_path, capsys):
    both = tmp_path / "both"
    assert cli.main([*MONO_RUN, "--compare-esc", "--out", str(both)]) == 0
    assert cli.main([*MONO_RUN, "--out", str(both)]) == 2
    assert "holds an ESC on/off comparison (esc_comparison.json" in capsys.readouterr().err
    assert not (both / "summary.json").exists()
    single = tmp_path / "single"
    assert cli.main([*MONO_RUN, "--out", str(single)]) == 0
    assert cli.main([*MONO_RUN, "--compare-esc", "--out", str(single)]) == 2
    assert "holds a single run (summary.json, timeseries.csv)" in capsys.readouterr().err
    assert not (single / "esc_on").exists()


def test_sigterm_while_writing_leaves_no_part_file(tmp_path, monkeypatch):
    import signal
    previous = signal.getsignal(signal.SIGTERM)

    def killed(data):
        os.kill(os.getpid(), signal.SIGTERM)   # the handler cli.main installs raises SystemExit(143) here
    _wrap_output_files(monkeypatch, killed)
    out = tmp_path / "run"
    try:
        with pytest.raises(SystemExit) as info:
            cli.main([*MONO_RUN, "--out", str(out)])
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert info.value.code == 143
    assert leftovers(out) == []


COSIM_RUN = ["run", SCENARIO, "--set", "duration=1"]


def test_a_killed_csv_helper_keeps_the_summary_and_names_the_missing_file(fmu_dir, tmp_path, monkeypatch, capsys):
    """The CSV writer process killed (SIGKILL) as the run starts: the run's result does not depend on it."""
    import json
    import signal

    from evesc.cosim import observers
    init = observers.CsvStream.__init__

    def killed(self, *args, **kwargs):
        init(self, *args, **kwargs)
        os.kill(self.proc.pid, signal.SIGKILL)
    monkeypatch.setattr(observers.CsvStream, "__init__", killed)
    out = tmp_path / "run"
    assert cli.main([*COSIM_RUN, "--fmu-dir", str(fmu_dir), "--no-plots", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == (f"evesc: error: timeseries.csv: the CSV writer process died (SIGKILL, "
                                    f"signal 9); summary.json and the other results are in {out}")
    assert "sine_with_dwell [cosim, ESC on]" in captured.out   # the run's summary is printed first
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing_outputs"] == {"timeseries.csv": "the CSV writer process died (SIGKILL, signal 9)"}
    assert sorted(p.name for p in out.iterdir()) == [".evesc.lock", "report.md", "summary.json"]


def test_a_killed_plot_helper_keeps_the_summary_and_leaves_no_part_plot(fmu_dir, tmp_path, monkeypatch, capsys):
    """The plot process killed (SIGKILL) while a plot is half-written: summary.json and timeseries.csv are
    kept, no plot (whole or half) is left, and the line names the plots."""
    import json
    import signal
    import time

    from evesc.analysis import plotter
    wait = plotter.PlotProcess.wait
    out = tmp_path / "run"

    def killed_while_drawing(self):
        deadline = time.monotonic() + 120
        while not list(out.glob(".*.png.*.part")):   # a plot being written
            assert self.proc.poll() is None and time.monotonic() < deadline, "no plot was seen half-written"
            time.sleep(0.001)
        os.kill(self.proc.pid, signal.SIGKILL)
        return wait(self)
    monkeypatch.setattr(plotter.PlotProcess, "wait", killed_while_drawing)
    assert cli.main([*COSIM_RUN, "--fmu-dir", str(fmu_dir), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"evesc: error: path.png, speed_radius.png, yaw_rate.png: the plot process died (SIGKILL, "
                   f"signal 9); summary.json and the other results are in {out}")
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["missing_outputs"]) == {"path.png", "speed_radius.png", "yaw_rate.png"}
    assert sorted(p.name for p in out.iterdir()) == [".evesc.lock", "report.md", "summary.json", "timeseries.csv"]
    assert "## Plots" in (out / "report.md").read_text() and ".png" not in (out / "report.md").read_text()


def _in_a_small_tmpfs(folder, command, size="64k"):
    """`command` run with `folder` a tmpfs of `size`, in a private user and mount namespace (unshare -rm);
    None where the namespace or the mount is refused."""
    import shlex
    import shutil
    if shutil.which("unshare") is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    script = f"mount -t tmpfs -o size={size} tmpfs {shlex.quote(str(folder))} || exit 99; exec {shlex.join(command)}"
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True)
    return None if proc.returncode == 99 or "unshare:" in proc.stderr else proc


def test_a_full_tmpdir_costs_the_plots_not_the_summary_and_is_named(tmp_path):
    """A full TMPDIR ended evesc run with an unnamed "OSError: [Errno 28]", exit 1, and no summary.json:
    the results go to the plot process through a temporary file."""
    small, out = tmp_path / "small-tmp", tmp_path / "out"
    proc = _in_a_small_tmpfs(small, ["env", f"TMPDIR={small}", sys.executable, "-m", "evesc.cli", "run",
                                     SCENARIO, "--mode", "mono", "--out", str(out)])
    if proc is None:
        pytest.skip("no private mount namespace here (unshare -rm refused)")
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("evesc: error: path.png, speed_radius.png, yaw_rate.png: the results could not be "
                           f"handed to the plot process through {small} (No space left on device"), last
    assert json.loads((out / "summary.json").read_text())["missing_outputs"]["path.png"]
    assert (out / "timeseries.csv").is_file() and not list(out.glob("*.png")) and not list(out.glob(".*part"))


def test_a_full_tmpdir_in_a_build_is_one_line_naming_the_file(tmp_path):
    """evesc build copies the package through TMPDIR: shutil's copy error listed every file it could not
    copy, on one line of thousands of characters, exit 1."""
    small = tmp_path / "small-tmp"
    proc = _in_a_small_tmpfs(small, ["env", f"TMPDIR={small}", sys.executable, "-m", "evesc.cli", "build",
                                     "--dest", str(tmp_path / "fmus")])
    if proc is None:
        pytest.skip("no private mount namespace here (unshare -rm refused)")
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"evesc: error: {small}/") and len(last) < 300, last
    assert last.endswith(": No space left on device (in the temporary folder: TMPDIR)"), last
