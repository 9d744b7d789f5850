import subprocess
import sys


def test_help_lists_the_stages():
    out = subprocess.run([sys.executable, "-m", "uns_pose", "--help"], capture_output=True, text=True, check=True).stdout
    for stage in ("make-sample", "sfm", "prepare"):
        assert stage in out


def test_stage_help_shows_config_fields():
    out = subprocess.run([sys.executable, "-m", "uns_pose", "prepare", "--help"], capture_output=True, text=True, check=True).stdout
    assert "--filter.min-mask-coverage" in out and "--reconstruct.max-faces" in out


def _run_in_process(capsys, *argv) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of the CLI run in this process (no interpreter start-up)."""
    from uns_pose.cli import main

    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_string_options_list_and_check_their_choices(capsys):
    _, out, _ = _run_in_process(capsys, "evaluate", "--help")
    assert "{alignment,pose}" in out and "{sample,pascal3d,objectnet3d}" in out
    _, out, _ = _run_in_process(capsys, "align", "--help")
    assert "{auto,dinov2_s,dinov2_b,dinov2_s_reg,dinov2_b_reg,imagenet," in out and "imagenet_mobilenetv2,offline}" in out
    assert "{mean_min,min_min}" in out and "{octahedral,flips,none}" in out and "{auto,all,anchors}" in out
    code, out, err = _run_in_process(capsys, "align", "--align.vertex-distance", "median")
    assert code == 2 and "median" in err + out


def test_tau_inf_parses_from_the_command_line():
    import math

    import tyro

    from uns_pose.align.stage import AlignStageConfig

    config = tyro.cli(AlignStageConfig, args=["--align.tau", "inf"])
    assert math.isinf(config.align.tau)
