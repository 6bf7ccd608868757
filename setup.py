"""Build step: ship the top-level `configs/` and `model_zoo/` inside the package.

They stay at the top of the repository (one copy in git, the paths a checkout's docs and users
type); a built wheel carries them as `guides_pl/configs` and `guides_pl/model_zoo`, read through
`guides_pl.shipped` (importlib.resources). Everything else lives in pyproject.toml."""

from setuptools import find_packages, setup

SHIPPED = {"guides_pl.configs": "configs", "guides_pl.model_zoo": "model_zoo"}

setup(
    packages=[*find_packages(include=["guides_pl", "guides_pl.*"]), *SHIPPED],
    package_dir=SHIPPED,
    package_data={
        "guides_pl": ["py.typed"],
        "guides_pl.configs": ["**/*.yaml"],
        # the small checkpoints the manifest's relative URLs point at (files/...): a wheel's zoo works offline
        "guides_pl.model_zoo": ["*.yaml", "*.md", "cards/*.md", "files/*.ckpt", "files/*.tar.gz"],
    },
)
