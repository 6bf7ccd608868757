"""GuidanceFinetune on real collected Lift demos: φ frozen, step-0 equivalence, schedule, resume,
control arm, loading without the base file. Both base policies, tiny sizes: the BC-Transformer on
low-dim obs, the Diffusion Policy with a camera (so its φ has a conv encoder to freeze)."""

from __future__ import annotations

import shutil
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch

from guides_pl.guidance.finetune import FollowGuidanceSchedule, GuidanceFinetune
from guides_pl.guidance.loading import load_guidance_module

TINY_BC = {"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4, "emb_dropout": 0.1}
TINY_DP = {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "horizon": 8, "n_action_steps": 4,
           "num_inference_steps": 4, "num_train_timesteps": 20}
WINDOWS = {"bc_transformer": {"frame_stack": 4, "seq_length": 1},
           "diffusion_policy": {"frame_stack": 2, "seq_length": 7, "rgb_keys": ["agentview_image"]}}
AEM = {"d_aem": 8, "n_heads": 2}


def _trainer(root: Path, **kw) -> pl.Trainer:
    kw.setdefault("max_epochs", 1)
    return pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, num_sanity_val_steps=0, default_root_dir=str(root), **kw)


def _dm(path: Path, arch: str):
    from guides_pl.data import RobomimicDataModule

    return RobomimicDataModule(str(path), batch_size=8, train_filter_key=None, valid_filter_key=None, **WINDOWS[arch])


def _labeled_copy(src: Path, dst: Path) -> Path:
    from guides_pl.instructor.label_cli import main as label_main

    shutil.copy(src, dst)
    assert label_main(["--data", str(dst)]) == 0
    return dst


def _train_base(arch: str, data: Path, root: Path) -> Path:
    if arch == "bc_transformer":
        from guides_pl.policies.lightning_modules import BCTransformerModule

        module = BCTransformerModule(config=TINY_BC, epoch_every_n_steps=1)
    else:
        from guides_pl.policies.configuration_diffusion import DiffusionConfig
        from guides_pl.policies.lightning_modules import DiffusionPolicyModule

        module = DiffusionPolicyModule(config=DiffusionConfig.cpu(**TINY_DP).to_dict(), epoch_every_n_steps=1,
                                       lr_warmup_steps=0)
    torch.manual_seed(0)
    trainer = _trainer(root, max_epochs=2)
    trainer.fit(module, _dm(data, arch))
    path = root / f"{arch}_base.ckpt"
    trainer.save_checkpoint(str(path))
    return path


_BASES: dict[str, Path] = {}


def _base(arch: str, request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    if arch not in _BASES:
        root = tmp_path_factory.mktemp(arch)
        raw = request.getfixturevalue("lift_hdf5" if arch == "bc_transformer" else "lift_hdf5_images")
        _BASES[arch] = _train_base(arch, _labeled_copy(raw, root / "labeled.hdf5"), root)
    return arch, _BASES[arch]


@pytest.fixture(params=["bc_transformer", "diffusion_policy"])
def base(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    """A trained tiny base checkpoint of each architecture (2 epochs of 1 step)."""
    return _base(request.param, request, tmp_path_factory)


@pytest.fixture()
def bc_base(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    """The schedule and resume logic does not depend on the architecture: BC only."""
    return _base("bc_transformer", request, tmp_path_factory)


@pytest.fixture()
def labeled_lift(request: pytest.FixtureRequest) -> Path:
    arch_ckpt = request.getfixturevalue("bc_base" if "bc_base" in request.fixturenames else "base")
    return arch_ckpt[1].parent / "labeled.hdf5"


def test_phi_is_frozen_and_decoder_and_aem_train(base, labeled_lift, tmp_path) -> None:
    arch, ckpt = base
    module = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=3, eta_budget=None)
    phi_ids = {id(p) for p in module.policy.encoder_parameters()}
    assert phi_ids and all(not p.requires_grad for p in module.policy.encoder_parameters())
    before = {n: p.detach().clone() for n, p in module.named_parameters()}
    grads_on_phi: list[str] = []

    class Spy(pl.Callback):
        def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
            grads_on_phi.extend(n for n, p in pl_module.named_parameters() if id(p) in phi_ids and p.grad is not None)
            # Optimizer holds only D and ψ.
            held = {id(p) for g in optimizer.param_groups for p in g["params"]}
            assert not held & phi_ids

    _trainer(tmp_path, max_steps=3, callbacks=[Spy()]).fit(module, _dm(labeled_lift, arch))
    assert not grads_on_phi
    after = dict(module.named_parameters())
    phi_names = [n for n, p in after.items() if id(p) in phi_ids]
    assert all(torch.equal(before[n], after[n]) for n in phi_names)
    changed = [n for n, p in after.items() if id(p) not in phi_ids and not torch.equal(before[n], p)]
    assert any(n.startswith("aem.") for n in changed) and any(n.startswith("policy.") for n in changed)
    # φ stays in eval mode (dropout off) while D trains.
    assert all(not m.training for m in module._phi_eval)


def test_phi_is_deterministic_while_fine_tuning(base, labeled_lift) -> None:
    """Parameter-free layers of φ are in eval too: the BC-Transformer's embedding dropout (0.1
    here) sits beside the decoder, outside every φ-only module (it was left in train mode)."""
    arch, ckpt = base
    module = GuidanceFinetune(str(ckpt), aem={**AEM, "dropout": 0.5}, schedule_override=1, eta_budget=None).train()
    dm = _dm(labeled_lift, arch)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    h = module.policy.obs_horizon
    obs = {k: v[:, -h:] if arch == "bc_transformer" else v[:, :h] for k, v in batch["obs"].items()}
    with torch.no_grad():
        assert torch.equal(module.policy.encode(obs), module.policy.encode(obs))
    assert any(isinstance(m, torch.nn.Dropout) and m.training for m in module.aem.modules())  # ψ's own dropout trains


@pytest.mark.parametrize("second_point", [False, True], ids=["default_point", "other_point"])
def test_guides_at_step_zero_is_the_base_policy(base, labeled_lift, second_point) -> None:
    """At every injection point (BC: transformer_output, tokens; DP: obs_latent, film) the
    zero-initialised AEM output gives the base policy's actions exactly."""
    from guides_pl.policies.checkpoint import load_policy_module

    arch, ckpt = base
    ref = load_policy_module(str(ckpt)).policy.eval()
    point = ref.injection_points[int(second_point)]
    module = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=1, eta_budget=None, inject_at=point).eval()
    assert module.policy.inject_at == point and module.metadata()["inject_at"] == point
    dm = _dm(labeled_lift, arch)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    g = module.guidance_for(batch["task"], batch["next_action"])
    assert g.shape == (8, ref.latent_dim) and torch.count_nonzero(g) == 0
    obs = {k: v[:, -ref.obs_horizon:] if arch == "bc_transformer" else v[:, : ref.obs_horizon] for k, v in batch["obs"].items()}
    torch.manual_seed(1)
    a_base = ref.act(obs)
    torch.manual_seed(1)
    a_guided = module.policy.act(obs, guidance=g)
    assert torch.equal(a_base, a_guided)


def test_schedule_follows_the_checkpoint_and_is_stored(bc_base, labeled_lift, tmp_path) -> None:
    arch, ckpt = bc_base
    module = GuidanceFinetune(str(ckpt), aem=AEM, base_epochs=900, min_epochs=1, eta_budget=None)
    s = module.schedule
    assert s.eta_params == module.aem.num_parameters() == sum(p.numel() for p in module.aem.parameters())
    assert s.theta_params == sum(p.numel() for p in module.policy.parameters())
    assert s.epochs == -(-s.eta_params * 900 // s.theta_params)  # ceil(|η|/|θ| · E)
    from_ckpt = GuidanceFinetune(str(ckpt), aem=AEM, min_epochs=2, eta_budget=None)
    assert from_ckpt.schedule.base_epochs == 2  # the base trained 2 epochs
    assert (from_ckpt.schedule.epochs, from_ckpt.schedule.clamped) == (2, "min")
    trainer = _trainer(tmp_path, max_epochs=50, callbacks=[FollowGuidanceSchedule()])
    trainer.fit(from_ckpt, _dm(labeled_lift, arch))
    assert trainer.current_epoch == 2 and trainer.global_step == 2  # 1 step per epoch, like the base
    out = tmp_path / "guided.ckpt"
    trainer.save_checkpoint(str(out))
    meta = torch.load(out, weights_only=True)["guides_pl"]
    assert meta["kind"] == "guidance" and meta["schedule"] == from_ckpt.schedule.to_dict()
    assert meta["epochs_trained"] == 2 and meta["base"]["epochs_trained"] == 2


def test_resume_continues_the_stored_schedule(bc_base, labeled_lift, tmp_path) -> None:
    arch, ckpt = bc_base
    first = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=3, eta_budget=None, follow_schedule=False)
    t1 = _trainer(tmp_path, max_epochs=1)  # stopped after 1 of its 3 epochs
    t1.fit(first, _dm(labeled_lift, arch))
    mid = tmp_path / "mid.ckpt"
    t1.save_checkpoint(str(mid))
    # Different schedule arguments now: the resumed run must keep E_η = 3 from the checkpoint.
    second = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=9, eta_budget=None)
    t2 = _trainer(tmp_path, max_epochs=100)  # the module's FollowGuidanceSchedule sets max_epochs
    t2.fit(second, _dm(labeled_lift, arch), ckpt_path=str(mid))
    assert second.schedule.epochs == 3 and t2.current_epoch == 3 and t2.global_step == 3


def test_control_arm_has_no_psi_and_the_same_schedule(bc_base, labeled_lift, tmp_path) -> None:
    arch, ckpt = bc_base
    guides = GuidanceFinetune(str(ckpt), aem=AEM, base_epochs=900, eta_budget=None)
    control = GuidanceFinetune(str(ckpt), guidance="none", aem=AEM, base_epochs=900, eta_budget=None)
    assert control.aem is None and control.schedule.epochs == guides.schedule.epochs
    assert not any(n.startswith("aem.") for n, _ in control.named_parameters())
    t = _trainer(tmp_path, max_steps=2)
    t.fit(control, _dm(labeled_lift, arch))
    path = tmp_path / "control.ckpt"
    t.save_checkpoint(str(path))
    loaded = load_guidance_module(str(path))
    assert loaded.aem is None and loaded.guidance_for(["t"], ["i"]) is None


def _optimizer_spy(held: list[set[int]]) -> pl.Callback:
    class Spy(pl.Callback):
        def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
            held.append({id(p) for g in optimizer.param_groups for p in g["params"]})
            held.append({id(m) for m in pl_module.modules() if not m.training})  # modules in eval

    return Spy()


def test_control_trains_everything_with_dropout_and_control_frozen_only_d(bc_base, labeled_lift, tmp_path) -> None:
    arch, ckpt = bc_base
    control = GuidanceFinetune(str(ckpt), guidance="none", trainable="all", optimizer="base", lr=5e-3, aem=AEM,
                               schedule_override=1, eta_budget=None)
    frozen = GuidanceFinetune(str(ckpt), guidance="none", aem=AEM, schedule_override=1, eta_budget=None)
    for module, expect_all in ((control, True), (frozen, False)):
        held: list[set[int]] = []
        before = {n: p.detach().clone() for n, p in module.policy.named_parameters()}
        _trainer(tmp_path, max_steps=2, callbacks=[_optimizer_spy(held)]).fit(module, _dm(labeled_lift, arch))
        params, in_eval = held[0], held[1]
        every = {id(p) for p in module.policy.parameters()}
        decoder = {id(p) for p in module.policy.decoder_parameters()}
        changed = {n for n, p in module.policy.named_parameters() if not torch.equal(before[n], p)}
        phi_names = {n for n, p in module.policy.named_parameters() if id(p) not in decoder}
        if expect_all:
            assert params == every and not in_eval  # every parameter, every module in train mode (dropout on)
            assert changed & phi_names
        else:
            assert params == decoder and in_eval and not changed & phi_names
    # the seed's control continues with the base run's optimizer settings, not the fine-tune's
    opt = control.configure_optimizers()
    assert opt.param_groups[0]["lr"] == 1e-4 and opt.param_groups[0]["weight_decay"] == 0.01
    h = control.policy.obs_horizon
    obs = {k: torch.randn(2, h, *v) for k, v in control.base.metadata["shape_meta"]["obs"].items()}
    control.train()
    with torch.no_grad():  # dropout on in φ too
        assert not torch.equal(control.policy.encode(obs), control.policy.encode(obs))


def test_base_optimizer_continues_the_base_schedule() -> None:
    from guides_pl.guidance.optim import base_optimizer

    p = [torch.nn.Parameter(torch.zeros(2))]
    multi = base_optimizer(p, {"lr": 1.0, "lr_scheduler": "multistep", "lr_milestones": [5, 20], "lr_decay_factor": 0.1},
                           base_epochs=10, base_steps=1000, run_steps=500)
    opt, sched = multi["optimizer"], multi["lr_scheduler"]["scheduler"]
    assert opt.param_groups[0]["lr"] == pytest.approx(0.1)  # milestone 5 passed in the base run
    for _ in range(10):
        sched.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(0.01)  # milestone 20 = 10 epochs into the fine-tune
    cos = base_optimizer(p, {"lr": 2.0, "lr_scheduler": "cosine", "lr_warmup_steps": 0}, 10, base_steps=300, run_steps=100)
    import math

    assert cos["optimizer"].param_groups[0]["lr"] == pytest.approx(2.0 * 0.5 * (1 + math.cos(math.pi * 300 / 400)))
    const = base_optimizer(p, {"lr": 3e-4, "weight_decay": 0.0, "betas": [0.95, 0.999]}, 10, 1000, 100)
    assert const.param_groups[0]["lr"] == 3e-4 and const.param_groups[0]["betas"] == (0.95, 0.999)


def test_guidance_checkpoint_loads_without_the_base_file(base, labeled_lift, tmp_path) -> None:
    arch, ckpt = base
    base_copy = tmp_path / "base_copy.ckpt"
    shutil.copy(ckpt, base_copy)
    module = GuidanceFinetune(str(base_copy), aem=AEM, schedule_override=3, eta_budget=None)
    t = _trainer(tmp_path, max_steps=3)
    t.fit(module, _dm(labeled_lift, arch))
    path = tmp_path / "guided.ckpt"
    t.save_checkpoint(str(path))
    base_copy.unlink()
    loaded = load_guidance_module(str(path))
    module.eval()
    g0 = module.guidance_for(["lift the cube"], ["Lift the cube vertically."])
    g1 = loaded.guidance_for(["lift the cube"], ["Lift the cube vertically."])
    assert torch.count_nonzero(g0) > 0 and torch.allclose(g0, g1)
    for (n, p), (n2, p2) in zip(module.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert n == n2 and torch.equal(p, p2), n


def test_bad_arguments_fail_clearly(base, tmp_path) -> None:
    _, ckpt = base
    with pytest.raises(ValueError, match="guidance"):
        GuidanceFinetune(str(ckpt), guidance="film")
    with pytest.raises(ValueError, match="unknown aem options"):
        GuidanceFinetune(str(ckpt), aem={"width": 3})
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        GuidanceFinetune(str(tmp_path / "nope.ckpt"))


def test_instructor_source_relabels_the_training_frames(tmp_path, request, tmp_path_factory) -> None:
    # Train on the Instructor's own answers (here the VLM without motion fine-tune, every 10th frame).
    _, ckpt = _base("diffusion_policy", request, tmp_path_factory)
    data = Path(shutil.copy(ckpt.parent / "labeled.hdf5", tmp_path / "data.hdf5"))  # the cache is written into it
    module = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=1, eta_budget=None, instruction_source="instructor",
                              instructor={"zero_shot": True, "image_size": 32, "camera": "agentview", "every": 10})
    dm = _dm(data, "diffusion_policy")
    _trainer(tmp_path, max_steps=1).fit(module, dm)
    store = dm.train_dataset.store
    first = store.next_action[store.offsets[0] : store.offsets[0] + 10]
    assert len(set(first.tolist())) == 1 and isinstance(first[0], str)  # held between queries
    from guides_pl.instructor.demo_io import read_labels

    kinematic = read_labels(data, store.demo_name[0])[1]
    assert list(store.next_action[: len(kinematic)]) != kinematic


def test_instructor_labels_follow_the_rollout_gate_and_are_cached_by_instructor_hash(tmp_path, request,
                                                                                     tmp_path_factory) -> None:
    """The relabeled training frames are queried exactly where a guided rollout over the demo
    queries; the answers are cached in the HDF5 under the Instructor's hash: the same Instructor
    reads them back, another one recomputes."""
    import h5py
    import numpy as np

    from guides_pl.guidance.gate import build_gate
    from guides_pl.guidance.instructor_labels import CACHE_GROUP, instructor_hash, relabel_with_instructor
    from guides_pl.guidance.rollout_policy import GuidedRolloutPolicy

    _, ckpt = _base("diffusion_policy", request, tmp_path_factory)
    data = shutil.copy(ckpt.parent / "labeled.hdf5", tmp_path / "data.hdf5")
    module = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=1, eta_budget=None)
    gate_opts = {"tau_sim": 0.999, "gate": "phi", "gate_reference": "last_query"}
    opts = {"zero_shot": True, "image_size": 32, "camera": "agentview", **gate_opts}
    dm = _dm(Path(data), "diffusion_policy")
    dm.setup("fit")
    first = relabel_with_instructor(dm, opts, policy=module.policy)
    n_demos = len(dm.train_dataset.store.demo_name)
    assert (first["computed_demos"], first["cached_demos"]) == (n_demos, 0) and 0 < first["queries"] < first["frames"]
    labels = dm.train_dataset.store.next_action.copy()
    with h5py.File(data, "r") as f:
        demo = dm.train_dataset.store.demo_name[0]
        (key,) = f[f"data/{demo}/{CACHE_GROUP}"]
        group = f[f"data/{demo}/{CACHE_GROUP}/{key}"]
        assert group.attrs["instructor_hash"] == instructor_hash(opts)
        queried = np.flatnonzero(group["queried"][()])
        obs = {k: f[f"data/{demo}/obs/{k}"][()] for k in f[f"data/{demo}/obs"]}

    class Recorder:
        field = "next_action"

        def __init__(self) -> None:
            self.asked: list[int] = []

        def reset(self) -> None:
            pass

        def __call__(self, o, task) -> str:
            self.asked.append(int(o["t"]))
            return "Move the gripper down."

    source = Recorder()
    gate = build_gate(0.999, backend="phi", policy=module.policy, reference="last_query")
    rollout = GuidedRolloutPolicy(module, source, gate=gate)
    rollout.reset()
    for t in range(len(obs["robot0_eef_pos"])):
        rollout({**{k: v[t] for k, v in obs.items()}, "t": t})
    assert source.asked == queried.tolist()  # the same frames as a rollout through the demo

    dm2 = _dm(Path(data), "diffusion_policy")
    dm2.setup("fit")
    again = relabel_with_instructor(dm2, opts, policy=module.policy)
    assert (again["computed_demos"], again["cached_demos"]) == (0, n_demos) and again["queries"] == first["queries"]
    assert list(dm2.train_dataset.store.next_action) == list(labels)
    other = {**opts, "seed": 7}  # another Instructor: another hash, computed, kept beside the first
    assert instructor_hash(other) != instructor_hash(opts)
    dm3 = _dm(Path(data), "diffusion_policy")
    dm3.setup("fit")
    assert relabel_with_instructor(dm3, other, policy=module.policy)["computed_demos"] == n_demos
    with h5py.File(data, "r") as f:
        assert len(f[f"data/{demo}/{CACHE_GROUP}"]) == 2
    # `mixed` trains on both: read from the cache, each window draws one
    from guides_pl.guidance.instructor_labels import MixedLabels

    mixed = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=1, eta_budget=None, instruction_source="mixed",
                             instructor=opts)
    dm4 = _dm(Path(data), "diffusion_policy")
    _trainer(tmp_path, max_steps=1).fit(mixed, dm4)
    assert isinstance(dm4.train_dataset.store.next_action, MixedLabels) and mixed.relabel_stats["computed_demos"] == 0


def test_instructor_hash_is_the_checkpoint_content(tmp_path) -> None:
    from guides_pl.guidance.instructor_labels import instructor_hash

    folder = tmp_path / "instructor"
    (folder / "sub").mkdir(parents=True)
    (folder / "model.safetensors").write_bytes(b"weights-1")
    (folder / "sub" / "vocab.json").write_text("{}")
    h1 = instructor_hash({"checkpoint": str(folder)})
    moved = shutil.copytree(folder, tmp_path / "elsewhere")
    assert instructor_hash({"checkpoint": str(moved)}) == h1  # content, not the path
    (folder / "model.safetensors").write_bytes(b"weights-2")
    assert instructor_hash({"checkpoint": str(folder)}) != h1


def test_mixed_source_draws_label_or_instructor_per_window() -> None:
    import numpy as np

    from guides_pl.guidance.instructor_labels import MixedLabels

    torch.manual_seed(0)
    mixed = MixedLabels(np.array(["label"] * 4, dtype=object), np.array(["instructor"] * 4, dtype=object), 0.5)
    draws = np.concatenate([mixed[np.array([0, 1, 2, 3])] for _ in range(200)])
    share = float((draws == "instructor").mean())
    assert 0.4 < share < 0.6 and set(mixed.tolist()) == {"label", "instructor"}
    assert set(MixedLabels(mixed.labels, mixed.instructor, 0.0)[np.arange(4)]) == {"label"}


def test_g_over_phi_ratio_is_logged_every_epoch_and_psi_has_its_own_decay(bc_base, labeled_lift, tmp_path) -> None:
    import csv

    from lightning.pytorch.loggers import CSVLogger

    arch, ckpt = bc_base
    module = GuidanceFinetune(str(ckpt), aem=AEM, schedule_override=2, eta_budget=None, aem_lr=1e-2,
                              aem_weight_decay=0.0)
    opt = module.configure_optimizers()
    (d_group, psi_group) = opt.param_groups
    assert (d_group["lr"], d_group["weight_decay"], psi_group["lr"], psi_group["weight_decay"]) == (1e-4, 0.01, 1e-2, 0.0)
    trainer = pl.Trainer(accelerator="cpu", max_epochs=2, enable_checkpointing=False, enable_progress_bar=False,
                         enable_model_summary=False, num_sanity_val_steps=0, logger=CSVLogger(str(tmp_path), name="l"))
    trainer.fit(module, _dm(labeled_lift, arch))
    rows = list(csv.DictReader(open(next(tmp_path.rglob("metrics.csv")))))
    ratios = [float(r["guidance/g_phi_ratio"]) for r in rows if r.get("guidance/g_phi_ratio")]
    assert len(ratios) == 2 and all(r > 0 for r in ratios)  # after the first step g is no longer 0
