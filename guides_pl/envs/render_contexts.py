"""Free robosuite's old render contexts inside their own GL context, at every hard reset.

With `hard_reset=True` (robosuite's default) each `env.reset()` builds a new MjSim and a new
offscreen render context; robosuite's default renderer ("mjviewer") never calls `_destroy_sim()`
for the old one, which is left to the cyclic GC (the sim and its context sit in reference
cycles). That had two costs:

* memory: the cycles are big (~320 MB of MuJoCo model/data and GL buffers the GC does not count),
  so the GC seldom ran and rollout workers grew ~320 MB per episode until the OOM killer came;
* frames: when the GC did reach an old context, freeing its `MjrContext` (robosuite's `__del__`,
  or mujoco's own destructor) deleted GL objects by name in whatever context was *current* — the
  live one, whose objects have the same small names — so every later frame was garbage.

`free_old_sims_on_hard_reset` frees the old context while it is current, before the new sim is
built, and collects the old sim's cycles right after the reset; the late `__del__` then has
nothing left to free. It patches the env instance (robosuite 1.5's `_initialize_sim`,
`_destroy_sim` and `reset`) and does nothing on envs without them.
"""

from __future__ import annotations

import gc
from typing import Any


def free_render_context(sim: Any) -> bool:
    """Free `sim`'s offscreen render context (GL objects, then the EGL/OSMesa context) while it
    is current. Returns True when something was freed; a second call is a no-op."""
    ctx = getattr(sim, "_render_context_offscreen", None)
    gl, con = getattr(ctx, "gl_ctx", None), getattr(ctx, "con", None)
    if gl is None or con is None:
        return False
    if getattr(gl, "_context", True) is None:  # robosuite's EGL/OSMesa contexts: already freed
        return False
    gl.make_current()
    con.free()  # mjr_freeContext, then the struct is reset: a second free() is a no-op
    gl.free()   # destroys the GL context and unbinds it; the next context makes itself current
    return True


def free_old_sims_on_hard_reset(env: Any) -> None:
    """Patch the robosuite env instance `env` so that its hard resets free the old sim at once."""
    initialize = getattr(env, "_initialize_sim", None)
    destroy = getattr(env, "_destroy_sim", None)
    reset = getattr(env, "reset", None)
    if initialize is None or destroy is None or reset is None:
        return

    def free_then_initialize(*args: Any, **kwargs: Any) -> None:
        free_render_context(getattr(env, "sim", None))
        initialize(*args, **kwargs)

    def free_then_destroy() -> None:
        free_render_context(getattr(env, "sim", None))
        destroy()

    def reset_then_collect() -> Any:
        obs = reset()
        if getattr(env, "hard_reset", False) and not getattr(env, "deterministic_reset", False):
            # the robots and controllers now point at the new sim: the old one is garbage, and
            # its render context is already freed, so collecting it is safe for the live frames
            gc.collect()
        return obs

    env._initialize_sim = free_then_initialize
    env._destroy_sim = free_then_destroy
    env.reset = reset_then_collect
