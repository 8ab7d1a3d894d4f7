"""Which (target, template) pairs each step trains on, as a pure function of the seed and
the step, so that a resumed run sees exactly the batches an uninterrupted one would.

Epoch e is a permutation of the training targets (seen categories) drawn with
``numpy.random.default_rng([seed, e, 1])``, each target paired with a template of its
category drawn uniformly by the same generator. With ``nearest`` > 0, each pair is instead
given, with that probability (a coin from ``default_rng([seed, e, 3])``), the target's
nearest template of its category by Chamfer distance (squared, mean both ways): the kind of
pair the retrieved setting tests, where the template is already close. The uniform draws
are the same either way. Step s of an epoch of
``len(targets) // batch`` steps takes the next ``batch`` pairs (the remainder is dropped);
DDP process ``rank`` of ``world`` trains on every ``world``-th of them (the sharding of
``torch.utils.data.DistributedSampler``), so the global batch is the same for any
number of processes. Flow times ``t ~ U[0, 1)`` come from a ``torch.Generator`` seeded
from ``[seed, s, 2]``, one per pair of the global batch.
"""

from __future__ import annotations

import numpy as np
import torch

import godeform

from .dataset import Dataset, DatasetError

__all__ = ["PairPlan"]


class PairPlan:
    """Pairs and flow times per step for ``dataset``'s training targets."""

    def __init__(self, dataset: Dataset, seed: int, batch_size: int, nearest: float = 0.0):
        if not 0.0 <= nearest <= 1.0:
            raise ValueError(f"nearest: {nearest} is not a probability in [0, 1]")
        self.seed, self.batch_size, self.nearest = seed, batch_size, nearest
        self.targets = dataset.ids("train", seen=True)
        by_category = dataset.templates_by_category()
        self.categories = {i: dataset.shapes[i].category for i in self.targets}
        for id, category in self.categories.items():
            if not by_category.get(category):
                raise DatasetError(f"{dataset.root / 'manifest.json'}: training target {id} has no template of its category {category}")
        self.templates = {c: by_category[c] for c in sorted(set(self.categories.values()))}
        self.steps_per_epoch = len(self.targets) // batch_size
        if self.steps_per_epoch == 0:
            raise DatasetError(f"{dataset.root / 'manifest.json'}: {len(self.targets)} training targets, fewer than one batch of {batch_size}")
        self._epoch: tuple[int, list] | None = None
        self.nearest_template = self._nearest_templates(dataset) if nearest > 0 else {}

    def _nearest_templates(self, dataset: Dataset) -> dict[str, str]:
        """Each training target's template of least Chamfer distance (ties: the first)."""
        points = {i: dataset.points(i) for i in self.template_ids()}
        out = {}
        for target in self.targets:
            choices = self.templates[self.categories[target]]
            x = dataset.points(target)
            d = godeform.chamfer_batch(np.stack([x] * len(choices)), np.stack([points[c] for c in choices]))[0]
            out[target] = choices[int(np.argmin(d))]
        return out

    def template_ids(self) -> list[str]:
        """Every template a pair can use."""
        return [t for ids in self.templates.values() for t in ids]

    def epoch(self, e: int) -> list[tuple[str, str]]:
        """The (target, template) pairs of epoch ``e`` in training order."""
        if self._epoch is None or self._epoch[0] != e:
            rng = np.random.default_rng([self.seed, e, 1])
            coins = np.random.default_rng([self.seed, e, 3]).random(len(self.targets))
            pairs = []
            for i, coin in zip(rng.permutation(len(self.targets)), coins):
                target = self.targets[i]
                choices = self.templates[self.categories[target]]
                template = choices[int(rng.integers(len(choices)))]
                pairs.append((target, self.nearest_template[target] if coin < self.nearest else template))
            self._epoch = (e, pairs)
        return self._epoch[1]

    def batch(self, step: int, rank: int = 0, world: int = 1) -> tuple[int, list[tuple[str, str]], torch.Tensor]:
        """Step ``step``'s epoch, this process's pairs and their flow times (B / world,)."""
        e, i = divmod(step, self.steps_per_epoch)
        pairs = self.epoch(e)[i * self.batch_size : (i + 1) * self.batch_size]
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, step, 2]).generate_state(1, np.uint64)[0] >> 1))
        t = torch.rand(self.batch_size, generator=g)
        return e, pairs[rank::world], t[rank::world]
