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


def test_each_stage_is_timed_and_estimated_and_every_change_told():
    now = [0.0]
    bar = RunProgress("align car", enabled=False, clock=lambda: now[0])
    told = []
    bar.listen(told.append)
    bar.stage("neural meshes", 4)
    now[0] = 10.0
    bar.tick("neural meshes")  # 1 of 4 in 10 s: 30 s to go at that pace
    stage = bar.snapshot()[0]
    assert (stage.done, stage.total, stage.elapsed_s, stage.remaining_s) == (1, 4, 10.0, 30.0)
    assert stage.describe() == "neural meshes 1/4, 10 s, about 30 s to go"
    now[0] = 40.0
    bar.tick("neural meshes", 3)
    bar.stage("pairs", 6)
    now[0] = 100.0  # the finished stage keeps its time; the new one has no estimate before its first item
    first, second = bar.snapshot()
    assert first.finished and first.elapsed_s == 40.0 and first.describe() == "neural meshes 4/4, done in 40 s"
    assert second.remaining_s is None and second.describe() == "pairs 0/6, 60 s"
    assert [len(s) for s in told] == [1, 1, 1, 2] and told[-1][1].name == "pairs"
    bar.close()
