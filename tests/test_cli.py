import subprocess
import sys


def test_help_lists_the_stages():
    out = subprocess.run([sys.executable, "-m", "uns_pose", "--help"], capture_output=True, text=True, check=True).stdout
    for stage in ("make-sample", "sfm", "prepare"):
        assert stage in out


def test_stage_help_shows_config_fields():
    out = subprocess.run([sys.executable, "-m", "uns_pose", "prepare", "--help"], capture_output=True, text=True, check=True).stdout
    assert "--filter.min-mask-coverage" in out and "--reconstruct.max-faces" in out
