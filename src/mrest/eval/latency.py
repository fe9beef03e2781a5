"""The latency setting of an evaluation: ideal, configured per stage, or from a runtime profile.

A runtime profile is the metrics JSON ``mrest run`` writes (``mrest.runtime.metrics``): its
``stages.<stage>.latency_ms.p50`` is the measured median latency of each stage.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrest.errors import ConfigError
from mrest.streams import parse_stage_values


@dataclass(frozen=True)
class LatencySetting:
    """Per-stage output latency used on the virtual clock."""

    latency_ms: dict[str, float] = field(default_factory=dict)
    """stage -> latency in ms; stages not named keep their spec latency (0 = ideal)."""
    source: str = "policy"
    """"policy" (stage specs as trained), "configured" (--latency-ms) or "profile"."""
    profile: str | None = None
    """Path of the runtime metrics JSON the latencies came from."""

    def seconds(self) -> dict[str, float] | None:
        """Argument for ``VirtualClockRunner(latency_s=...)``; None keeps the spec latencies."""
        if not self.latency_ms:
            return None
        return {s: ms / 1000.0 for s, ms in self.latency_ms.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "latency_ms": dict(sorted(self.latency_ms.items())),
                "profile": self.profile}


def parse_latency_ms(items: Sequence[str]) -> dict[str, float]:
    """["slow=120", "mid=8"] -> {"slow": 120.0, "mid": 8.0}."""
    return parse_stage_values(items, "--latency-ms",
                              "STAGE=MILLISECONDS with a non-negative number, e.g. slow=120",
                              lambda ms: math.isfinite(ms) and ms >= 0)


def profile_latency_ms(path: Path) -> dict[str, float]:
    """Median (p50) latency per stage from a runtime metrics JSON."""
    if not path.exists():
        raise ConfigError(f"latency profile {str(path)!r} does not exist")
    try:
        stages = json.loads(path.read_text())["stages"]
        out = {s: float(v["latency_ms"]["p50"]) for s, v in stages.items()}
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"latency profile {str(path)!r} is not a runtime metrics JSON with "
                          f"stages.<stage>.latency_ms.p50 ({e!r})") from e
    bad = [s for s, ms in out.items() if not math.isfinite(ms)]
    if bad:
        raise ConfigError(f"latency profile {str(path)!r}: no latency measured for {bad}")
    return out


def resolve_latency(configured: Sequence[str] = (), profile: str | Path | None = None
                    ) -> LatencySetting:
    """Combine a profile and explicit per-stage values (explicit ones win)."""
    ms: dict[str, float] = {}
    source = "policy"
    if profile is not None:
        ms.update(profile_latency_ms(Path(profile)))
        source = "profile"
    if configured:
        ms.update(parse_latency_ms(configured))
        source = "configured" if profile is None else "profile+configured"
    return LatencySetting(ms, source, None if profile is None else str(profile))


def check_stages(setting: LatencySetting, stages: Sequence[str]) -> None:
    unknown = sorted(set(setting.latency_ms) - set(stages))
    if unknown:
        raise ConfigError(f"latency given for unknown stages {unknown}; the policy's stages are "
                          f"{list(stages)}")
