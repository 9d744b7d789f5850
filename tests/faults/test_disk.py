"""A full disk (here: a file-size limit) fails the run with one line and keeps every earlier file."""

from __future__ import annotations

import hashlib
import resource
import subprocess
import sys


def _digests(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_write_that_does_not_fit_keeps_the_previous_cache(damaged):
    data, out = damaged
    before = _digests(out)

    def limit_file_size():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))  # every cache entry here is bigger than 1 KB

    cmd = [sys.executable, "-m", "uns_pose", "align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline",
           "--force"]
    run = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=limit_file_size)
    assert run.returncode == 2, run.stderr[-2000:]
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "cannot write (File too large); its previous version, if any, is kept" in last
    assert _digests(out) == before  # nothing changed, no temporary file left behind


def test_two_aligns_at_once_on_one_output_folder_leave_it_whole(damaged, capsys):
    """Last writer wins: every file is replaced by an atomic rename, so each is whole, whichever run wrote it."""
    import json

    from tests.faults.conftest import align

    data, out = damaged
    cmd = [sys.executable, "-m", "uns_pose", "align", "--category", "car", "--data", str(data), "--out", str(out), "--features", "offline",
           "--force"]
    runs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for run in runs:
        assert run.wait() == 0, run.stderr.read()[-2000:]
    for path in out.rglob("*.json"):
        json.loads(path.read_text())
    assert not list(out.rglob("*.tmp"))
    assert align(data, out) == 0  # a third run works from what they left (interleaved writes may make it re-key the summary)
    summary = json.loads((out / "car" / "alignment" / "summary.json").read_text())
    for seq in summary["reference_from_source"]:
        assert json.loads((out / "car" / "alignment" / f"{seq}.json").read_text())["reference_seq"] == summary["reference"]
    capsys.readouterr()
    assert align(data, out) == 0 and "[cached]" in capsys.readouterr().out  # and then the folder is consistent and cached
