"""The background training's progress line (mirrors viewer/training.py)."""

from viewer.training import TrainingProgress


def test_the_progress_line_says_how_long_is_left_at_the_pace_so_far():
    assert TrainingProgress().describe() == "preparing the training frames…"
    early = TrainingProgress(fraction=0.01, epoch=1, epochs=60, loss=2.5, elapsed_s=12)
    assert early.remaining_s() is None and "to go" not in early.describe()
    quarter = TrainingProgress(fraction=0.25, epoch=15, epochs=60, loss=1.2, elapsed_s=150)
    assert quarter.remaining_s() == 450
    assert quarter.describe() == "epoch 15/60, loss 1.200, 2 min so far, about 8 min to go"
    halfway = TrainingProgress(fraction=0.5, epoch=1, epochs=2, elapsed_s=45)  # a recorded number, not a clock
    assert "45 s so far" in halfway.describe()
