from uns_pose.progress import RunProgress, StageProgress, run_progress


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


def test_a_stage_estimates_its_time_left_from_its_pace():
    started = StageProgress("neural meshes", done=1, total=4, elapsed_s=10.0)  # plain numbers, no clock
    assert started.remaining_s == 3 * started.elapsed_s and started.describe() == "neural meshes 1/4, 10 s, about 30 s to go"
    assert StageProgress("pairs", 0, 6, 60.0).remaining_s is None  # no item done: too early to say
    finished = StageProgress("neural meshes", 4, 4, 40.0)
    assert finished.finished and finished.remaining_s == 0.0 and finished.describe() == "neural meshes 4/4, done in 40 s"


class FakeClock:
    """A clock the test moves by hand: what RunProgress reads instead of time (no wall clock)."""

    def __init__(self):
        self.now = 0

    def __call__(self) -> int:
        return self.now


def test_each_stage_is_timed_by_the_given_clock_and_every_change_told():
    clock = FakeClock()
    bar = RunProgress("align car", enabled=False, clock=clock)
    told = []
    bar.listen(told.append)
    bar.stage("neural meshes", 4)
    clock.now = 10
    bar.tick("neural meshes")
    assert bar.snapshot()[0] == StageProgress("neural meshes", 1, 4, clock.now - 0)
    clock.now = 40
    bar.tick("neural meshes", 3)
    bar.stage("pairs", 6)
    clock.now = 100  # the finished stage keeps the clock reading of its last item; the new one runs on
    first, second = bar.snapshot()
    assert first == StageProgress("neural meshes", 4, 4, 40 - 0) and second == StageProgress("pairs", 0, 6, 100 - 40)
    assert [len(s) for s in told] == [1, 1, 1, 2] and told[-1][1].name == "pairs"
    bar.close()
