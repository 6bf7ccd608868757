"""A local Ray instance for the Ray tests (`ray.init(num_cpus=2)`), retried on loaded cores."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any


def local_ray(ray: Any, **init_kwargs: Any) -> Iterator[Any]:
    """Start Ray with 2 CPUs (extra `ray.init` arguments pass through), yield it, shut it down.

    Ray gives its raylet a fixed 30 s to register; on two busy cores that can run out, so the
    start is tried 4 times before the error is raised."""
    for attempt in range(4):
        try:
            ray.init(num_cpus=2, include_dashboard=False, **init_kwargs)
            break
        except Exception as err:  # noqa: BLE001 - any start failure is retried, the last one raised
            ray.shutdown()
            if attempt == 3:
                raise RuntimeError(f"a local Ray instance did not start in 4 tries (cores too busy?): {err}") from err
    yield ray
    ray.shutdown()
