"""`zoo:NAME` references, accepted wherever a checkpoint path is: the one resolver (the checkpoint
reader, `guides_pl.policies.checkpoint_io.local_checkpoint`, and the command lines use it)."""

from __future__ import annotations

ZOO_PREFIX = "zoo:"
_PATH_FLAGS = ("--ckpt_path", "--model.init_from", "--model.base_ckpt", "--ckpt")


def is_zoo_ref(value: str) -> bool:
    return isinstance(value, str) and value.startswith(ZOO_PREFIX)


def resolve_path(value: str) -> str:
    """Return a local file path for `value`: a plain path unchanged, `zoo:NAME` downloaded
    (or found in the cache) and verified first."""
    if not is_zoo_ref(value):
        return value
    from guides_pl.zoo.download import fetch

    return str(fetch(value[len(ZOO_PREFIX):]))


def resolve_checkpoint_arg(argv: list[str]) -> list[str]:
    """Rewrite `--ckpt_path zoo:NAME` (and `=` forms) in a command line to local paths."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if "=" in arg and arg.split("=", 1)[0] in _PATH_FLAGS:
            flag, value = arg.split("=", 1)
            out.append(f"{flag}={resolve_path(value)}")
        elif arg in _PATH_FLAGS and i + 1 < len(argv):
            out.extend([arg, resolve_path(argv[i + 1])])
            i += 1
        else:
            out.append(arg)
        i += 1
    return out
