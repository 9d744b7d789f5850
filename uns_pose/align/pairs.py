"""The pairs of a category on disk and on the executor: :class:`DiskPairCache`, one atomic file
per solved pair, and :class:`ExecutorPairTasks`, the pairs it lacks and the repair's pair losses
as executor tasks."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from uns_pose.align.config import AlignConfig
from uns_pose.align.distances import pair_terms
from uns_pose.align.ransac import score_transforms
from uns_pose.align.solvers import solve_pairs
from uns_pose.align.stage_config import AlignStageConfig
from uns_pose.devices import resolve_device
from uns_pose.errors import UnsPoseError
from uns_pose.execution import Executor
from uns_pose.features.neural_mesh import NeuralMesh
from uns_pose.io import atomic_write_json, config_key, file_digest, read_cache, read_json, to_jsonable
from uns_pose.layout import CategoryLayout
from uns_pose.progress import RunProgress, run_progress


class DiskPairCache:
    """:class:`uns_pose.align.solvers.PairCache` in ``alignment/pairs/<source>__<reference>.json``,
    one atomic file per pair, keyed by the pair solver's settings and both neural meshes' files: a
    run stopped (killed, out of memory) after some pairs resumes from the next one."""

    def __init__(self, layout: CategoryLayout, config: AlignConfig, backbone: str):
        self.layout = layout
        self.config = config
        self.settings = config_key(replace(config, alpha=0.0, tau=0.0), backbone)  # (alpha, tau) index the results instead
        self._keys: dict = {}
        self._records: dict = {}  # {(source, reference): results} as read or written in this run: one read per pair file

    def _key(self, source: str, reference: str) -> str:
        """The pair's key, from the neural meshes as they were when first asked (one stat per file and run)."""
        if (source, reference) not in self._keys:
            stamps = file_digest(self.layout.neural_mesh(source)), file_digest(self.layout.neural_mesh(reference))
            self._keys[(source, reference)] = config_key(self.settings, *stamps)
        return self._keys[(source, reference)]

    @staticmethod
    def _variant(alpha: float, tau: float) -> str:
        return json.dumps([alpha, to_jsonable(tau)])

    def _results(self, source: str, reference: str) -> dict:
        if (source, reference) not in self._records:
            record = read_cache(self.layout.pair_record(source, reference), read_json)
            ok = isinstance(record, dict) and record.get("key") == self._key(source, reference) and isinstance(record.get("results"), dict)
            self._records[(source, reference)] = record["results"] if ok else {}
        return self._records[(source, reference)]

    def get(self, source: str, reference: str, alpha: float, tau: float):
        hit = self._results(source, reference).get(self._variant(alpha, tau))
        return None if hit is None else (np.asarray(hit[0], np.float64), float(hit[1]))

    def put(self, source: str, reference: str, alpha: float, tau: float, reference_from_source: np.ndarray, loss: float) -> None:
        results = {**self._results(source, reference), self._variant(alpha, tau): [reference_from_source, loss]}
        atomic_write_json(self.layout.pair_record(source, reference), {"key": self._key(source, reference), "results": results})
        self._records[(source, reference)] = to_jsonable(results)  # as a later read would give it


class ExecutorPairTasks:
    """:class:`uns_pose.align.solvers.PairTasks` on the configured executor (Ray), as tasks of
    ``--pairs-per-task`` pairs; each worker reads the neural meshes from their caches, so the
    driver builds no pair terms."""

    def __init__(self, config: AlignStageConfig, executor: Executor, cache: DiskPairCache, *, progress: bool | RunProgress = True):
        self.config, self.executor, self.cache, self.progress = config, executor, cache, progress

    def _chunks(self, pairs: list) -> list[list]:
        size = max(1, self.config.execution.pairs_per_task)
        return [pairs[i : i + size] for i in range(0, len(pairs), size)]

    def solve(self, pairs: list[tuple[str, str]], candidates: list[tuple[float, float]]) -> None:
        """Every pair the cache does not answer at every (alpha, tau) of ``candidates``, solved and
        written to the cache as each task finishes."""
        config, cache = self.config, self.cache
        missing = [p for p in pairs if any(cache.get(*p, a, t) is None for a, t in candidates)]
        chunks = self._chunks(missing)
        tasks = [(config, c, cache.config, candidates) for c in chunks]
        names = [f"pairs {c[0][0]}..{c[-1][1]}" for c in chunks]
        with run_progress(self.progress, f"align pairs {config.category}") as bar:
            bar.stage("pairs solved", len(missing))
            for index, result in self.executor.map(_solve_chunk, tasks, names, desc=f"align pairs {config.category}"):
                if isinstance(result, UnsPoseError):
                    raise result
                for src, ref, alpha, tau, T, loss in result:
                    cache.put(src, ref, alpha, tau, T, loss)
                bar.tick("pairs solved", len(chunks[index]))

    def score(self, requests: list[tuple[str, str, np.ndarray]], alpha: float, tau: float) -> list[np.ndarray]:
        """[(N,) loss of each request's pair at its transforms (N, 4, 4) target <- source] (the
        check of the ambiguous turns scores every aligned pair, which the driver never solved)."""
        config = self.config
        by_pair: dict = {}
        for index, (source, target, _) in enumerate(requests):
            by_pair.setdefault((source, target), []).append(index)
        chunks = self._chunks(list(by_pair))
        tasks = [(config, [(s, t, [requests[i][2] for i in by_pair[(s, t)]]) for s, t in c], self.cache.config, alpha, tau)
                 for c in chunks]
        names = [f"pair losses {c[0][0]}..{c[-1][1]}" for c in chunks]
        out: list = [None] * len(requests)
        with run_progress(self.progress, f"repair {config.category}") as bar:
            bar.stage("pairs scored", len(by_pair))
            for index, result in self.executor.map(_score_chunk, tasks, names, desc=f"repair {config.category}"):
                if isinstance(result, UnsPoseError):
                    raise result
                for pair, losses in zip(chunks[index], result):
                    for i, loss in zip(by_pair[pair], losses):
                        out[i] = loss
                bar.tick("pairs scored", len(chunks[index]))
        return out


def _solve_chunk(config: AlignStageConfig, pairs: list[tuple[str, str]], align: AlignConfig, candidates) -> list[tuple]:
    """A Ray task: the chunk's pairs from the neural meshes cached under ``config.out``."""
    return solve_pairs(_cached_meshes(config, {s for pair in pairs for s in pair}), pairs, align, candidates,
                       resolve_device(config.features.device))


def _score_chunk(config: AlignStageConfig, chunk: list[tuple[str, str, list[np.ndarray]]], align: AlignConfig, alpha: float,
                 tau: float) -> list[list[np.ndarray]]:
    """A Ray task: each pair's losses at its transforms, from the neural meshes cached under ``config.out``."""
    meshes = _cached_meshes(config, {s for source, target, _ in chunk for s in (source, target)})
    device = resolve_device(config.features.device)
    out = []
    for source, target, transforms in chunk:
        terms = pair_terms(meshes[source], meshes[target], align.vertex_distance, device)
        out.append([score_transforms(terms, T, alpha, tau) for T in transforms])
    return out


def _cached_meshes(config: AlignStageConfig, sequences) -> dict[str, NeuralMesh]:
    """{sequence: its neural mesh read from the cache}; a task's input."""
    meshes = {}
    for seq in sequences:
        mesh = read_cache(config.layout.neural_mesh(seq), NeuralMesh.load)
        if mesh is None:
            raise UnsPoseError(f"{config.layout.neural_mesh(seq)}: no readable neural mesh for the pair task")
        meshes[seq] = mesh
    return meshes
