"""The progress line of the long commands: one renderer (cli/console.py), fed either by the driver's
progress file (``activelo run``) or straight from the work (``activelo data synth``); a live rich
display on a terminal, plain lines without escape codes on a pipe."""

import os
import pty
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ESC = "\x1b"


def _env() -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE")}
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    e["COLUMNS"] = "200"  # rich's width where the terminal does not say
    return e


def _on_a_terminal(argv: list[str]) -> tuple[int, str]:
    """Run ``argv`` with stderr on a pseudo-terminal (stdout piped); return code and what the terminal got."""
    master, slave = pty.openpty()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, env=_env())
    os.close(slave)
    got = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        got += chunk
    os.close(master)
    p.stdout.read()
    return p.wait(timeout=120), got.decode("utf-8", "replace")


# A driver's progress file, phase after phase, shown by RunDisplay the way `activelo run` does.
RUN_SCRIPT = textwrap.dedent("""
    import json, logging, sys
    from pathlib import Path
    from activelo_dist.cli.console import QuietConsole, RunDisplay
    from activelo_dist.pipeline.progress import ProgressWriter

    exp = Path(sys.argv[1])
    with QuietConsole(exp / "run.log") as con:
        display = RunDisplay(con, exp / "progress.json")
        display.tick()                        # no file yet
        w = ProgressWriter(exp / "progress.json", steps_total=4)
        for fields in [dict(phase="pool", detail="generate or check the pool", run="", n_runs=0),
                       dict(phase="synth", preset="tiny", seq_done=3, seq_total=8, detail="snow000"),
                       dict(run="baseline-kiss_icp", phase="evaluate", detail="classical baseline kiss_icp",
                            round=0, n_rounds=0),
                       dict(run="activelo-s0", run_index=1, n_runs=1, round=1, n_rounds=2, phase="train",
                            train_dir=str(exp / "train"), epoch_from=0, epoch_to=3),
                       dict(phase="score", detail="5 sequences", steps_done=2),
                       dict(phase="done", detail="", steps_done=4)]:
            w.update(**fields)
            if fields["phase"] == "train":  # Ray Train's snapshot of the epoch reached
                (exp / "train").mkdir()
                (exp / "train" / "checkpoint_manager_snapshot.json").write_text(json.dumps(
                    {"latest_checkpoint_result": {"metrics": {"global_epoch": 1, "loss": 0.25}}}))
            display.tick()
            display.tick()                    # the same phase again: no second line on a pipe
            if fields["phase"] == "pool":
                logging.getLogger("activelo_dist.x").warning("a warning on the terminal")
        print("Ray worker noise")             # fd 1 is the log file inside
        con.echo("result line")
""")

RUN_LINES = ["starting Ray", "pool: generate (if absent) and check the sequences",
             "WARNING activelo_dist.x: a warning on the terminal",
             "synth 'tiny': 3/8 sequences (last snow000) · 38%",
             "baseline-kiss_icp: classical baseline kiss_icp on the test split",
             "activelo-s0 (1/1) · round 1/2 · train epoch 2/3 (loss 0.250) · 0%",
             "activelo-s0 (1/1) · round 1/2 · score 5 sequences · 50%, ETA", "done: writing the summary"]


def test_run_progress_on_a_pipe_is_one_plain_line_per_phase(tmp_path):
    r = subprocess.run([sys.executable, "-c", RUN_SCRIPT, str(tmp_path)], capture_output=True, text=True,
                       timeout=120, env=_env())
    assert r.returncode == 0, r.stderr
    assert ESC not in r.stderr and ESC not in r.stdout
    lines = r.stderr.splitlines()
    assert len(lines) == len(RUN_LINES), r.stderr  # one per phase although each was ticked twice
    for line, want in zip(lines, RUN_LINES, strict=True):
        assert line.startswith(want), (line, want)
        assert line.endswith("]") or "WARNING" in line, line  # ... [m:ss] elapsed
    assert r.stdout == "result line\n"
    assert "Ray worker noise" in (tmp_path / "run.log").read_text()


def test_run_progress_on_a_terminal_is_a_live_line(tmp_path):
    rc, term = _on_a_terminal([sys.executable, "-c", RUN_SCRIPT, str(tmp_path)])
    assert rc == 0, term
    assert "\r" + ESC + "[2K" in term  # redrawn in place
    for want in RUN_LINES:
        assert want in term, (want, term)
    # the phases share one line; only the warning got a line of its own, above it
    assert term.split("done: writing the summary")[0].count("\n") == 1
    assert "a warning on the terminal\r\npool: generate" in term


def test_synth_reports_each_sequence_plainly_when_piped(tmp_path):
    out = tmp_path / "pool"
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "data", "synth", "--preset", "tiny", "--no-ray",
                        "--out", str(out)], capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stderr
    assert ESC not in r.stderr and ESC not in r.stdout
    lines = r.stderr.splitlines()
    assert lines[0].startswith(f"synth: generating the 'tiny' pool into {out}")
    assert lines[1].startswith("synth 'tiny': 0/8 sequences · 0%")
    assert any(ln.startswith("synth 'tiny': 1/8 sequences (last clear000) · 12%, ETA") for ln in lines), lines
    assert lines[-1].startswith("synth 'tiny': 8/8 sequences (last test_s2_0) · 100%"), lines
    assert "wrote " in r.stdout and (out / "catalog.parquet").is_file()
    log = (out / "logs" / "synth.log").read_text()
    assert "synth 8/8 sequences: test_s2_0" in log  # the same count in the log, one line per sequence
