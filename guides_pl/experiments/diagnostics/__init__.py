"""Experiment diagnostics around the method's guided rollout policy (`guides_pl.guidance`):
instruction-source wrappers for the instruction-accuracy sweep (`corrupt`), text ablations
(`rewrite`) and the on-policy agreement with the expert oracle (`oracle_agreement`); the
builders the experiment runner names in its rollout specs (`builder`); and the guidance-leverage
measurement of a checkpoint (`leverage`). The method never imports this package."""
