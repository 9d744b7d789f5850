"""The category-level logic on hand-built pairwise transforms: exact ones from known world frames,
with chosen edges flipped by 180 degrees (the typical failure of a symmetric shape)."""

import numpy as np
import pytest

from uns_pose.align.graph import (
    choose_reference,
    consensus_transforms,
    cycle_inconsistency,
    disagreement,
    paths,
    reference_ties,
    transforms_for_reference,
)
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of
from uns_pose.synthetic.generate import random_similarity

NAMES = [f"v{i}" for i in range(6)]
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z, in the source's frame


def _worlds(seed: int = 0) -> dict[str, np.ndarray]:
    """{name: world_from_canonical}: the generator's random similarities (scale 0.5-2)."""
    rng = np.random.default_rng(seed)
    return {name: random_similarity(rng, 1.0) for name in NAMES}


def _pairwise(worlds: dict, flipped: set = frozenset()) -> dict:
    """{(target, source): target_from_source} for every ordered pair; edges in ``flipped`` (either
    direction) composed with a flip."""
    out = {}
    for a in NAMES:
        for b in NAMES:
            if a == b:
                continue
            T = worlds[a] @ np.linalg.inv(worlds[b])
            if frozenset((a, b)) in flipped:
                T = T @ FLIP if a < b else np.linalg.inv(worlds[b] @ np.linalg.inv(worlds[a]) @ FLIP)
            out[(a, b)] = T
    return out


def _errors(worlds: dict, reference: str, chosen: dict) -> dict[str, float]:
    return {s: float(rotation_angle_deg(rotation_of(T), rotation_of(worlds[reference] @ np.linalg.inv(worlds[s]))))
            for s, T in chosen.items()}


def test_exact_pairwise_transforms_are_cycle_consistent_and_reproduced():
    worlds = _worlds()
    pairwise = _pairwise(worlds)
    assert max(cycle_inconsistency(pairwise, NAMES, "v0").values()) < 1e-4
    chosen = consensus_transforms(pairwise, NAMES, "v0")
    assert max(_errors(worlds, "v0", chosen).values()) < 1e-4
    assert len(paths(pairwise, NAMES, "v0", "v3")) == len(NAMES) - 1  # direct + one through each other video


def test_consensus_repairs_a_flipped_edge_that_the_direct_alignment_keeps():
    worlds = _worlds(1)
    pairwise = _pairwise(worlds, {frozenset(("v0", "v2"))})
    direct = transforms_for_reference(pairwise, NAMES, "v0", consensus=False)
    assert _errors(worlds, "v0", direct)["v2"] == pytest.approx(180.0, abs=1e-3)  # the flip is really there
    repaired = transforms_for_reference(pairwise, NAMES, "v0", consensus=True)
    assert max(_errors(worlds, "v0", repaired).values()) < 1e-4
    # The flipped edge shows as the failure score of its video: every other path disagrees with it.
    assert disagreement(pairwise, NAMES, "v0", direct)["v2"] > 90
    assert disagreement(pairwise, NAMES, "v0", repaired)["v2"] < 1e-3


def test_reference_choice_avoids_the_video_whose_alignments_are_inconsistent():
    worlds = _worlds(2)
    # v4 is a bad video: its alignments to three of the five others come out flipped.
    pairwise = _pairwise(worlds, {frozenset(("v4", k)) for k in ("v0", "v1", "v2")})
    reference, scores = choose_reference(pairwise, NAMES)
    assert reference != "v4" and scores["v4"] == max(scores.values())
    assert scores[reference] < scores["v4"]
    # v0, v1 and v2 each score 18 degrees, equal but for float noise (2e-7 degrees here, whose sign
    # depends on the SIMD path): a tie, and ties go to the first name.
    assert reference_ties(scores) == ["v0", "v1", "v2"] and reference == "v0"
    # Under v0, three of v4's five paths share its flip: the majority the consensus follows, and
    # every video's failure score is float noise, with no order to assert.
    chosen = consensus_transforms(pairwise, NAMES, reference)
    assert max(disagreement(pairwise, NAMES, reference, chosen).values()) < 1e-6


def test_choose_reference_breaks_ties_by_name():
    same = {name: np.eye(4) for name in NAMES}  # every alignment the identity: all scores exactly 0
    reference, scores = choose_reference(_pairwise(same), NAMES)
    assert reference == "v0" and set(scores.values()) == {0.0}


def test_anchor_pairs_are_n_k_and_paths_go_through_the_anchors():
    from scipy.spatial.transform import Rotation

    from uns_pose.align.graph import anchor_pairs, choose_anchors, choose_reference, hubs, paths, transforms_for_reference
    from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of

    rng = np.random.default_rng(0)
    names = [f"v{i}" for i in range(10)]
    world = {}
    for s in names:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3)
        world[s] = T  # canonical <- s
    anchors = choose_anchors({s: float(i % 4) for i, s in enumerate(names)}, 3)
    assert anchors == ["v3", "v7", "v2"]  # the highest quality, ties by name
    pairs = anchor_pairs(names, anchors)
    assert len(pairs) == len(names) * 3 - 3 * 4 // 2
    pairwise = {}
    for a, b in pairs:
        pairwise[(a, b)] = np.linalg.inv(world[a]) @ world[b]
        pairwise[(b, a)] = np.linalg.inv(pairwise[(a, b)])
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    pairwise[("v3", "v5")] = pairwise[("v3", "v5")] @ flip  # one wrong direct pair...
    pairwise[("v5", "v3")] = np.linalg.inv(pairwise[("v3", "v5")])
    assert sorted(hubs(pairwise, names)) == sorted(anchors)
    assert len(paths(pairwise, names, "v3", "v5")) == 3  # direct + through the two other anchors
    assert len(paths(pairwise, names, "v3", "v7")) == 9  # an anchor source: through every video
    reference, scores = choose_reference(pairwise, names)
    assert reference in anchors and set(scores) == set(anchors)
    chosen = transforms_for_reference(pairwise, names, "v3")  # ...outvoted by the two paths through the other anchors
    for s in names:
        truth = np.linalg.inv(world["v3"]) @ world[s]
        assert rotation_angle_deg(rotation_of(chosen[s]), rotation_of(truth)) < 1e-6, s


def test_synchronisation_lets_a_repaired_anchor_vote_where_the_two_step_paths_are_outvoted():
    from uns_pose.align.graph import anchor_pairs, consensus_transforms, synchronise

    names = [f"v{i}" for i in range(8)]
    rng = np.random.default_rng(3)
    world = {s: random_similarity(rng, 1.0) for s in names}  # world <- s
    anchors = ["v0", "v1", "v2"]
    pairwise = {}
    for a, b in anchor_pairs(names, anchors):
        pairwise[(a, b)] = np.linalg.inv(world[a]) @ world[b]
        pairwise[(b, a)] = np.linalg.inv(pairwise[(a, b)])
    for a, b in (("v0", "v1"), ("v0", "v5")):  # the reference's pairs with an anchor and with a video: flipped
        pairwise[(a, b)] = pairwise[(a, b)] @ FLIP
        pairwise[(b, a)] = np.linalg.inv(pairwise[(a, b)])

    def error(chosen, s):
        return float(rotation_angle_deg(rotation_of(chosen[s]), rotation_of(np.linalg.inv(world["v0"]) @ world[s])))

    two_step = consensus_transforms(pairwise, names, "v0")
    assert error(two_step, "v1") < 1e-6  # the anchor is outvoted back by its paths through the five videos...
    assert error(two_step, "v5") == pytest.approx(180.0, abs=1e-3)  # ...but v5's paths use the flipped direct v0 <- v1
    synchronised = synchronise(pairwise, names, "v0", two_step)
    assert max(error(synchronised, s) for s in names) < 1e-6
    assert synchronised is not two_step and error(transforms_for_reference(pairwise, names, "v0"), "v5") < 1e-6


def test_the_second_round_of_anchors_replaces_an_anchor_whose_alignments_are_wrong():
    from uns_pose.align.graph import anchor_pairs, consistency_through_anchors, second_round_anchors

    names = [f"v{i}" for i in range(9)]
    rng = np.random.default_rng(5)
    world = {s: random_similarity(rng, 1.0) for s in names}
    pairwise = {}
    for a, b in anchor_pairs(names, ["v0", "v1", "v2", "v3"]):
        pairwise[(a, b)] = np.linalg.inv(world[a]) @ world[b]
        if "v3" in (a, b) and b not in ("v4",):  # the anchor v3 aligns wrongly to all but one video
            pairwise[(a, b)] = pairwise[(a, b)] @ random_similarity(rng, 1.0)
        pairwise[(b, a)] = np.linalg.inv(pairwise[(a, b)])
    score = consistency_through_anchors(pairwise, names, ["v0", "v1", "v2", "v3"])
    assert max(score, key=score.get) == "v3" and all(np.isfinite(list(score.values())))
    joining = second_round_anchors(pairwise, names, ["v0", "v1", "v2", "v3"])
    # Four join (an anchor's own score has one path fewer per anchor, so here the videos outrank even the right anchors).
    assert joining == ["v4", "v5", "v6", "v7"]
    exact = consistency_through_anchors(pairwise, names, ["v0", "v1", "v2"])  # without v3 as an anchor, its own pairs alone disagree
    assert exact["v3"] > 30 and max(v for s, v in exact.items() if s != "v3") < 1e-4


def _turned_graph(seed: int, names: list[str], p_wrong: float = 0.35) -> tuple[dict, dict]:
    """Exact pairs between random rotations, each wrong with probability ``p_wrong`` by a quarter or
    half turn about z (a near-symmetric object's confusions): ({(a, b): a <- b}, {name: world <- name})."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    world = {}
    for s in names:
        world[s] = np.eye(4)
        world[s][:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    pairwise = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            T = np.linalg.inv(world[a]) @ world[b]
            if rng.random() < p_wrong:
                turn = np.eye(4)
                turn[:3, :3] = Rotation.from_rotvec([0, 0, rng.choice([np.pi / 2, np.pi, -np.pi / 2])]).as_matrix()
                T = T @ turn
            pairwise[(a, b)], pairwise[(b, a)] = T, np.linalg.inv(T)
    return pairwise, world


def test_synchronisation_only_lowers_its_cost_and_ends_where_no_video_moves():
    from uns_pose.align.graph import synchronisation_cost, synchronise

    names = [f"v{i}" for i in range(8)]
    for seed in range(10):
        pairwise, _ = _turned_graph(seed, names)
        start = transforms_for_reference(pairwise, names, "v0", consensus=False)
        result = synchronise(pairwise, names, "v0", start)
        assert synchronisation_cost(pairwise, result) <= synchronisation_cost(pairwise, start) + 1e-9
        again = synchronise(pairwise, names, "v0", result)
        assert all(np.array_equal(again[s], result[s]) for s in names), seed


def test_the_synchronisation_keeps_the_start_of_lowest_cost_among_the_hubs():
    from uns_pose.align.graph import synchronisation_cost, synchronise, synchronised_transforms

    names = [f"v{i}" for i in range(8)]
    for seed in range(40):
        pairwise, world = _turned_graph(seed, names)
        single = synchronise(pairwise, names, "v0", consensus_transforms(pairwise, names, "v0"))
        multi = synchronised_transforms(pairwise, names, "v0")
        assert synchronisation_cost(pairwise, multi) <= synchronisation_cost(pairwise, single) + 1e-9
        if seed == 30:  # the reference's own consensus descends to a wrong agreement; another hub's start to the truth
            truth = {s: np.linalg.inv(world["v0"]) @ world[s] for s in names}
            assert synchronisation_cost(pairwise, single) > synchronisation_cost(pairwise, multi) + 100
            assert max(_errors_from(truth, multi).values()) < 1e-6


def _errors_from(truth: dict, chosen: dict) -> dict[str, float]:
    return {s: float(rotation_angle_deg(rotation_of(chosen[s]), rotation_of(truth[s]))) for s in truth}
