from uns_pose.progress import RunProgress, run_progress


def test_one_bar_sums_its_stages():
    bar = RunProgress("align car", enabled=False)
    bar.stage("prepare", 3)
    for _ in range(3):
        bar.tick("prepare")
    bar.stage("pairs", 4)
    bar.tick("pairs", 2)
    assert bar.describe() == "prepare 3/3 · pairs 2/4"
    assert bar.counts == (5, 7)
    bar.stage("pairs", 6)  # declared again: the stage restarts, the total follows
    assert bar.describe() == "prepare 3/3 · pairs 0/6" and bar.counts == (3, 9)
    bar.close()


def test_stage_functions_join_the_callers_bar_or_draw_their_own():
    outer = RunProgress("align car", enabled=False)
    with run_progress(outer, "prepare car") as bar:
        assert bar is outer
    with run_progress(False, "prepare car") as own:
        assert own is not outer and own.desc == "prepare car"


def test_nothing_is_drawn_before_the_first_stage(capsys):
    RunProgress("align car").close()
    assert capsys.readouterr().err == ""
