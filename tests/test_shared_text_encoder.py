"""One sentence encoder per process: the Reflector's execution log and the AEM's text encoder
share the loaded model and its embedding cache."""

from __future__ import annotations

import numpy as np
import torch

from guides_pl.guidance.text_encoder import get_text_encoder
from guides_pl.reflector.embed import SentenceEncoder


def test_the_reflector_embedder_reuses_the_guidance_text_encoder():
    shared = get_text_encoder()
    reflector = SentenceEncoder()
    texts = ["Condition: The gripper is open. Action: Approach the cube.", "Lift the cube vertically."]
    before = shared.stats.misses + shared.stats.hits
    vecs = reflector(texts)
    assert reflector._load() is shared  # no second copy of MiniLM in the process
    assert shared.stats.misses + shared.stats.hits == before + len(texts)  # went through its cache
    assert vecs.dtype == np.float32 and vecs.shape == (2, shared.dim) == (2, reflector.dim)
    np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-5)
    torch.testing.assert_close(torch.from_numpy(vecs), shared.encode(texts))
    assert reflector(texts[:0]).shape == (0, shared.dim)
