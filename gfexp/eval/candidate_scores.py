"""Score targets of the `scorer` planning head: offline for a fixed vocabulary, online for refined proposals.

Both go through `gfexp.eval.pdm.score_candidates` (gfexp's own scorer, every candidate of a scene in
one tracker call), so the two agree exactly on the same trajectories.

    vocabulary (Hydra-MDP):  <dataset>/scores/<key>.npy  float32 [samples, K, columns], token order;
                             key = sha256(vocabulary bytes, ScorerConfig, ReferenceConfig,
                             SCORER_VERSION, columns, tokens); computed once, reused, and a changed
                             scorer config or version gives another file.
    refined (released code): the batch's detached proposals scored in the training step; the
                             seconds it took are the source's `last_seconds`.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from gfexp import checksums
from gfexp.errors import UserError
from gfexp.eval.config import SCORER_VERSION, ReferenceConfig, ScorerConfig
from gfexp.io import write_atomic
from gfexp.progress import progress

SCORES_DIR = "scores"
STILL_M = 0.1  # m: a step shorter than this keeps the previous heading (a standing vocabulary entry)


def with_headings(xy: np.ndarray) -> np.ndarray:
    """[..., T, 2] positions at 0.5 s (ego frame, start at the origin heading +x) -> [..., T, 3].

    The heading at pose i is the direction of the chord from pose i-1 to pose i+1 (the origin before
    the first): on a circular arc that chord is parallel to the tangent at pose i. The last pose
    extends the turn of the one before; steps shorter than `STILL_M` keep the previous heading.
    """
    xy = np.asarray(xy, dtype=np.float64)
    pts = np.concatenate([np.zeros(xy.shape[:-2] + (1, 2)), xy], axis=-2)  # origin first
    chord = pts[..., 2:, :] - pts[..., :-2, :]  # pose i+1 minus pose i-1, for i = 0 .. T-2
    heading = np.arctan2(chord[..., 1], chord[..., 0])
    still = np.linalg.norm(chord, axis=-1) < 2 * STILL_M
    out = np.zeros(xy.shape[:-1])
    prev = np.zeros(xy.shape[:-2])
    for i in range(xy.shape[-2] - 1):
        prev = np.where(still[..., i], prev, heading[..., i])
        out[..., i] = prev
    if xy.shape[-2] >= 3:
        turn = np.angle(np.exp(1j * (out[..., -2] - out[..., -3])))
        last_still = np.linalg.norm(xy[..., -1, :] - xy[..., -2, :], axis=-1) < STILL_M
        out[..., -1] = np.where(last_still, out[..., -2], out[..., -2] + turn)
    else:
        out[..., -1] = out[..., -2] if xy.shape[-2] > 1 else 0.0
    return np.concatenate([xy, out[..., None]], axis=-1)


def cache_key(vocabulary: np.ndarray, tokens: Sequence[str], cfg: ScorerConfig, ref_cfg: ReferenceConfig) -> str:
    """The content address of a vocabulary's targets on a split: everything the numbers depend on."""
    from gfexp.eval.pdm import CANDIDATE_COLUMNS

    parts = {
        "vocabulary": hashlib.sha256(np.ascontiguousarray(vocabulary, dtype=np.float32).tobytes()).hexdigest(),
        "vocabulary_shape": list(np.shape(vocabulary)),
        "scorer": cfg.model_dump(mode="json"), "reference": ref_cfg.model_dump(mode="json"),
        "scorer_version": SCORER_VERSION, "columns": list(CANDIDATE_COLUMNS),
        "tokens": hashlib.sha256("\n".join(tokens).encode()).hexdigest(),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:32]


def vocabulary_scores(dataset, vocabulary: np.ndarray, *, config: ScorerConfig | None = None,
                      reference: ReferenceConfig | None = None, chunk: int = 8) -> np.ndarray:
    """The targets [samples, K, columns] of a vocabulary [K, 8, 3] on a dataset folder (SampleDataset),
    read from `<dataset>/scores/<key>.npy` when it is there and intact, else computed and written."""
    cfg, ref_cfg = config or ScorerConfig(), reference or ReferenceConfig()
    vocabulary = np.asarray(vocabulary, dtype=np.float32)
    path = Path(dataset.path) / SCORES_DIR / f"{cache_key(vocabulary, dataset.tokens, cfg, ref_cfg)}.npy"
    if path.is_file() and path.name in checksums.recorded(path.parent) and checksums.problem(path) is None:
        return np.load(path, allow_pickle=False)
    scores = _score_vocabulary(dataset, vocabulary, cfg, ref_cfg, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.save(buf, scores, allow_pickle=False)
    write_atomic(path, buf.getvalue())
    checksums.record(path)  # a damaged file is computed again, never read
    write_atomic(path.with_suffix(".json"), json.dumps(_describe(vocabulary, cfg, ref_cfg, scores), indent=1))
    return scores


def _score_vocabulary(dataset, vocabulary, cfg, ref_cfg, chunk: int) -> np.ndarray:
    from gfexp.eval.pdm import CANDIDATE_COLUMNS, score_candidates

    tokens = list(dataset.tokens)
    out = []
    with progress(total=len(tokens), desc=f"scoring a {len(vocabulary)}-trajectory vocabulary") as bar:
        for i in range(0, len(tokens), chunk):
            records = [dataset.record(t) for t in tokens[i:i + chunk]]
            cands = np.broadcast_to(vocabulary, (len(records),) + vocabulary.shape)
            out.append(score_candidates(records, cands, cfg, ref_cfg))
            bar.update(len(records))
    return np.concatenate(out) if out else np.zeros((0, len(vocabulary), len(CANDIDATE_COLUMNS)), np.float32)


def _describe(vocabulary, cfg, ref_cfg, scores) -> dict:
    """What a cache file holds, for a person reading the folder (the key already pins it)."""
    from gfexp.eval.pdm import CANDIDATE_COLUMNS

    return {"columns": list(CANDIDATE_COLUMNS), "shape": list(scores.shape), "scorer_version": SCORER_VERSION,
            "vocabulary_shape": list(vocabulary.shape), "scorer": cfg.model_dump(mode="json"),
            "reference": ref_cfg.model_dump(mode="json")}


class ScoreSource:
    """Targets [B, K, columns] for a batch: `source(tokens, candidates [B, K, 8, 3])`. `last_seconds`
    is the wall time of the last call (what the trainer logs as `train/score_targets_s`)."""

    last_seconds: float = 0.0

    def __call__(self, tokens: Sequence[str], candidates: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        try:
            return self.targets(list(tokens), candidates)
        finally:
            self.last_seconds = time.perf_counter() - start

    def targets(self, tokens: list[str], candidates: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class OfflineScores(ScoreSource):
    """Rows of the vocabulary caches of one or more splits, by token."""

    def __init__(self, tables: Sequence[tuple[Sequence[str], np.ndarray]]):
        self.rows = {t: (table, i) for tokens, table in tables for i, t in enumerate(tokens)}

    def targets(self, tokens, candidates):
        missing = [t for t in tokens if t not in self.rows]
        if missing:
            raise UserError("no cached vocabulary scores for this token (the scorer head scores the splits "
                            "it was bound to)", key="token", value=missing[0])
        return np.stack([self.rows[t][0][self.rows[t][1]] for t in tokens])


class OnlineScores(ScoreSource):
    """The batch's candidates scored now, on the records `record(token)` gives."""

    def __init__(self, record: Callable[[str], object], *, config: ScorerConfig | None = None,
                 reference: ReferenceConfig | None = None, chunk: int = 8):
        self.record, self.cfg, self.ref_cfg = record, config or ScorerConfig(), reference or ReferenceConfig()
        self.chunk = chunk

    def targets(self, tokens, candidates):
        from gfexp.eval.pdm import CANDIDATE_COLUMNS, score_candidates

        # chunks of 8 scenes: 16 x 64 candidates in one call took 0.80 s, two calls of 8 x 64 0.49 s
        # (2-core CPU; larger batches fall out of cache, as score_split's chunks)
        candidates = np.asarray(candidates)
        parts = [score_candidates([self.record(t) for t in tokens[i:i + self.chunk]],
                                  candidates[i:i + self.chunk], self.cfg, self.ref_cfg)
                 for i in range(0, len(tokens), self.chunk)]
        return np.concatenate(parts) if parts else np.zeros(candidates.shape[:2] + (len(CANDIDATE_COLUMNS),), np.float32)


def record_lookup(datasets: Sequence) -> Callable[[str], object]:
    """token -> SceneRecord over several dataset folders (train and val)."""
    owner = {t: ds for ds in datasets for t in ds.tokens}

    def record(token: str):
        if token not in owner:
            raise UserError("no scene record for this token (the scorer head scores the splits it was bound to)",
                            key="token", value=token)
        return owner[token].record(token)

    return record
