"""What a dataset bag holds (``motion-primitives dataset info``): counts per participant,
action and target, lengths, durations and sample rates."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..bags import LabeledDemonstration, list_topics, read_demonstrations


@dataclass(frozen=True)
class DatasetInfo:
    path: str
    topics: dict[str, str]
    movements: int
    participants: dict[str, int]
    actions: dict[str, int]
    targets: dict[str, int]
    dimensions: dict[int, int]
    samples: dict[str, float]          # min, median, mean, max
    durations_s: dict[str, float]
    rates_hz: dict[str, float]
    frames: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def _stats(values: np.ndarray) -> dict[str, float]:
    return {"min": float(values.min()), "median": float(np.median(values)),
            "mean": float(values.mean()), "max": float(values.max())}


def summarize_demos(demos: Sequence[LabeledDemonstration], path: str = "", topics: dict[str, str] | None = None) -> DatasetInfo:
    lengths = np.array([d.trajectory.num_samples for d in demos], dtype=np.float64)
    durations = np.array([d.trajectory.duration for d in demos])
    rates = np.array([1.0 / d.trajectory.sample_period for d in demos])
    count = lambda key: dict(sorted(Counter(key(d) for d in demos).items()))  # noqa: E731
    return DatasetInfo(
        path=path, topics=topics or {}, movements=len(demos),
        participants=count(lambda d: d.participant), actions=count(lambda d: d.action),
        targets=count(lambda d: d.target_label), dimensions=count(lambda d: d.trajectory.dim),
        samples=_stats(lengths), durations_s=_stats(durations), rates_hz=_stats(rates),
        frames=count(lambda d: d.frame_id),
    )


def summarize(path: str | Path, topics: Sequence[str] | None = None, progress: bool = False) -> DatasetInfo:
    return summarize_demos(read_demonstrations(path, topics, progress=progress), str(path), list_topics(path))


def format_info(info: DatasetInfo) -> str:
    def table(title: str, counts: dict) -> list[str]:
        width = max((len(str(k)) for k in counts), default=1)
        return [f"{title}:"] + [f"  {str(k) or '(none)':<{width}}  {v:6d}" for k, v in counts.items()]

    stats = lambda s, unit, fmt: ", ".join(f"{k} {v:{fmt}}{unit}" for k, v in s.items())  # noqa: E731
    lines = [f"{info.path}: {info.movements} movements", "topics:"]
    lines += [f"  {topic}  ({kind})" for topic, kind in sorted(info.topics.items())]
    lines += table("participants", info.participants) + table("actions", info.actions)
    lines += table("targets", info.targets)
    lines += [f"dimensions: {', '.join(f'D={d}: {n}' for d, n in info.dimensions.items())}",
              f"frames: {', '.join(f'{f or chr(39) * 2}: {n}' for f, n in info.frames.items())}",
              f"samples: {stats(info.samples, '', '.1f')}",
              f"durations: {stats(info.durations_s, ' s', '.3f')}",
              f"rates: {stats(info.rates_hz, ' Hz', '.2f')}"]
    return "\n".join(lines)
