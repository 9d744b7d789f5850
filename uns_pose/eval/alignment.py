"""The ZSP protocol for alignment: relative rotation error (scale removed) of every video against
the reference, Acc@30/15/10 and the median, per category and averaged over categories."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uns_pose.align.graph import hubs, transforms_for_reference
from uns_pose.align.symmetry import SymmetryEstimate, angle_modulo_symmetry, fold_name
from uns_pose.data.labels import SequenceLabel
from uns_pose.geometry.transforms import rotation_angle_deg, rotation_of


@dataclass(frozen=True)
class AccuracyReport:
    """Rotation accuracy over n items (percentages and degrees)."""

    n: int
    acc30: float
    acc15: float
    acc10: float
    median: float

    @staticmethod
    def from_errors(errors) -> "AccuracyReport":
        e = np.asarray(list(errors), dtype=np.float64)
        if e.size == 0:
            return AccuracyReport(0, float("nan"), float("nan"), float("nan"), float("nan"))
        return AccuracyReport(int(e.size), 100 * float((e < 30).mean()), 100 * float((e < 15).mean()), 100 * float((e < 10).mean()),
                              float(np.median(e)))


def true_reference_from_source(labels: dict[str, SequenceLabel], reference: str, source: str) -> np.ndarray:
    """GT (4, 4) reference_from_source from ZSP-style labels (x_seq = trans x_labelref)."""
    return labels[reference].sequence_from_reference @ np.linalg.inv(labels[source].sequence_from_reference)


def alignment_errors(reference_from_source: dict[str, np.ndarray], reference: str, labels: dict[str, SequenceLabel],
                     symmetry: SymmetryEstimate | None = None) -> dict[str, float]:
    """Rotation error (degrees) of every labelled source != reference; with ``symmetry``, the
    symmetry-aware error: minimised over the turns about up that its order allows."""
    out = {}
    for s, T in reference_from_source.items():
        if s == reference or s not in labels or reference not in labels:
            continue
        R_gt = rotation_of(true_reference_from_source(labels, reference, s))
        if symmetry is None:
            out[s] = float(rotation_angle_deg(rotation_of(T), R_gt))
        else:
            out[s] = float(angle_modulo_symmetry(rotation_of(T), R_gt, symmetry.up, symmetry.order))
    return out


def errors_for_reference(pairwise: dict, names: list[str], reference: str, labels: dict[str, SequenceLabel],
                         consensus: bool = True) -> dict[str, float]:
    """Errors when ``reference`` is used (the same method, direct or consensus), from the cached pairwise transforms."""
    return alignment_errors(transforms_for_reference(pairwise, names, reference, consensus), reference, labels)


@dataclass(kw_only=True, frozen=True)
class CategoryEvaluation:
    """Alignment accuracy of one category: the automatic reference and random references."""

    category: str
    reference: str
    automatic: AccuracyReport
    random_references: tuple[str, ...]
    random: tuple[AccuracyReport, ...]
    errors: dict
    symmetric: AccuracyReport | None = None
    """The automatic reference's accuracy modulo the estimated symmetry (None: none estimated)."""
    symmetry_order: float = 1

    def random_mean_std(self, metric: str) -> tuple[float, float]:
        values = np.array([getattr(r, metric) for r in self.random])
        return float(values.mean()), float(values.std())


def evaluate_category_alignment(category: str, reference: str, pairwise: dict, labels: dict[str, SequenceLabel],
                                n_random: int = 5, seed: int = 0, consensus: bool = True,
                                symmetry: SymmetryEstimate | None = None, transforms: dict | None = None) -> CategoryEvaluation:
    """Accuracy with the chosen ``reference`` and with ``n_random`` other random references (from
    the cached pairwise transforms, so no re-alignment is needed); with the alignment's
    ``symmetry``, also the chosen reference's symmetry-aware accuracy. ``transforms`` are the
    alignment's own {sequence: reference_from_source} (after its repair); without them the chosen
    reference's are recomputed from the pairs like the random references'."""
    names = sorted({s for _, s in pairwise} | {t for t, _ in pairwise})
    reference_from_source = transforms if transforms is not None else transforms_for_reference(pairwise, names, reference, consensus)
    errors = alignment_errors(reference_from_source, reference, labels)
    rng = np.random.default_rng(seed)
    labelled = [n for n in hubs(pairwise, names) if n in labels]  # a reference needs a pair with every video
    others = list(rng.choice(labelled, size=min(n_random, len(labelled)), replace=False)) if labelled else []
    random = tuple(AccuracyReport.from_errors(errors_for_reference(pairwise, names, r, labels, consensus).values()) for r in others)
    symmetric = None
    if symmetry is not None:
        symmetric = AccuracyReport.from_errors(alignment_errors(reference_from_source, reference, labels, symmetry).values())
    return CategoryEvaluation(
        category=category,
        reference=reference,
        automatic=AccuracyReport.from_errors(errors.values()),
        random_references=tuple(others),
        random=random,
        errors=errors,
        symmetric=symmetric,
        symmetry_order=1 if symmetry is None else symmetry.order,
    )


def format_evaluation(results: list[CategoryEvaluation]) -> str:
    """A table: per category, the automatic reference and random references (mean ± std), then the mean."""
    head = "| category | reference | n | Acc30 | Acc15 | Acc10 | median (deg) | random refs Acc30 | Acc15 | Acc10 | median |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        a = r.automatic
        rnd = [r.random_mean_std(m) for m in ("acc30", "acc15", "acc10", "median")]
        lines.append(f"| {r.category} | {r.reference} (auto) | {a.n} | {a.acc30:.1f} | {a.acc15:.1f} | {a.acc10:.1f} | {a.median:.1f} | "
                     + " | ".join(f"{m:.1f} ± {s:.1f}" for m, s in rnd) + " |")
    if len(results) > 1:
        mean = lambda attr: float(np.mean([getattr(r.automatic, attr) for r in results]))  # noqa: E731
        rmean = lambda attr: float(np.mean([r.random_mean_std(attr)[0] for r in results]))  # noqa: E731
        lines.append(f"| mean | | | {mean('acc30'):.1f} | {mean('acc15'):.1f} | {mean('acc10'):.1f} | {mean('median'):.1f} | "
                     f"{rmean('acc30'):.1f} | {rmean('acc15'):.1f} | {rmean('acc10'):.1f} | {rmean('median'):.1f} |")
    for r in results:
        if r.symmetric is not None:
            s = r.symmetric
            lines.append(f"{r.category}: symmetry about up {fold_name(r.symmetry_order)}; modulo it, Acc30 {s.acc30:.1f}, "
                         f"Acc15 {s.acc15:.1f}, Acc10 {s.acc10:.1f}, median {s.median:.1f} deg (plain: Acc30 {r.automatic.acc30:.1f})")
    return "\n".join(lines)
