"""guides-pl: GUIDES (Guidance Using Instructor-Distilled Embeddings) for PyTorch Lightning.

Layers, lowest first: data, envs → policies → instructor → guidance → reflector → evaluation;
zoo is usable from any layer; cli/lightning_cli/quickstart are the entry points. Subpackages are
imported lazily (lightning alone takes seconds to import), so `import guides_pl` is cheap.
"""

__version__ = "0.1.0"
