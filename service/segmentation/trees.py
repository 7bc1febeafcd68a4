"""Gradient-boosted trees the segmenter's learned steps evaluate (fitted with scikit-learn in ``training``, stored as
JSON beside the code that computes their features): the merge of neighbouring objects (``merge``) and the objectness
of each object (``objectness``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BoostedTrees:
    """A binary gradient-boosted ensemble of regression trees: probability = sigmoid(``init`` + ``rate`` *
    the sum of each tree's leaf value). Trees as (T, N) arrays over their nodes: ``feature`` index (-1 at a
    leaf), ``threshold`` (go left when the feature is <= it), ``left`` / ``right`` child node, ``value``."""

    features: tuple[str, ...]
    init: float
    rate: float
    feature: np.ndarray
    threshold: np.ndarray
    left: np.ndarray
    right: np.ndarray
    value: np.ndarray
    depth: int

    def to_dict(self) -> dict:
        return {
            "features": list(self.features),
            "init": self.init,
            "rate": self.rate,
            "depth": self.depth,
            "trees": [
                {k: getattr(self, k)[t].tolist() for k in ("feature", "threshold", "left", "right", "value")}
                for t in range(self.feature.shape[0])
            ],
        }

    @classmethod
    def from_dict(cls, data: dict, expected: tuple[str, ...], kind: str) -> BoostedTrees:
        """Trees from :meth:`to_dict` output; ValueError (naming the trees' ``kind``, e.g. "merge") when they are
        not for the ``expected`` features, in that order, or are malformed."""
        try:
            features = tuple(data["features"])
            if features != expected:
                raise ValueError(f"{kind} trees are for features {list(features)}, this service computes {expected}")
            trees = data["trees"]
            size = max(len(t["feature"]) for t in trees)

            def stack(key, fill, dtype):
                out = np.full((len(trees), size), fill, dtype=dtype)
                for i, t in enumerate(trees):
                    out[i, : len(t[key])] = t[key]
                return out

            merged = cls(
                features,
                float(data["init"]),
                float(data["rate"]),
                stack("feature", -1, np.int64),
                stack("threshold", 0.0, np.float64),
                stack("left", -1, np.int64),
                stack("right", -1, np.int64),
                stack("value", 0.0, np.float64),
                int(data["depth"]),
            )
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"malformed {kind} trees: {exc!r}") from None
        inner = merged.feature >= 0
        if (merged.feature >= len(expected)).any() or ((merged.left >= size) | (merged.right >= size)).any():
            raise ValueError(f"malformed {kind} trees: a node refers to a feature or child that does not exist")
        if (inner & ((merged.left < 0) | (merged.right < 0))).any() or not np.isfinite(merged.threshold).all():
            raise ValueError(f"malformed {kind} trees: an inner node lacks a child or a finite threshold")
        return merged

    def probability(self, x: np.ndarray) -> np.ndarray:
        """(N,) probability of the positive class for each row of ``x`` (N, features)."""
        trees = np.arange(self.feature.shape[0])[:, None]
        node = np.zeros((self.feature.shape[0], x.shape[0]), dtype=np.int64)
        pairs = np.arange(x.shape[0])[None, :]
        for _ in range(self.depth):
            f = self.feature[trees, node]
            inner = f >= 0
            go_left = x[pairs, np.maximum(f, 0)] <= self.threshold[trees, node]
            node = np.where(inner, np.where(go_left, self.left[trees, node], self.right[trees, node]), node)
        raw = self.init + self.rate * self.value[trees, node].sum(axis=0)
        return 1.0 / (1.0 + np.exp(-raw))
