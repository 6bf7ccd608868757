# guides-pl model zoo. Schema: model_zoo/README.md; validated by guides_pl.zoo.manifest.
schema_version: 1
entries:
- name: lift-instructor-tiny
  kind: instructor
  architecture: tiny-llava
  tasks:
  - Lift
  epochs: 4
  description: Tiny LLaVA (random init, trained fully) on kinematic labels of the
    30 Lift demos, 32x32 agentview
  card: cards/lift-instructor-tiny.md
  metrics: []
  files:
  - name: lift-instructor-tiny.tar.gz
    url: files/lift-instructor-tiny.tar.gz
    size: 2803272
    sha256: 7e0b0af21470cb81928b930f0d98312a14974e8117eb0558dfd746588bdf03ee
- name: lift-bct-base
  kind: base-policy
  architecture: bc_transformer
  tasks:
  - Lift
  epochs: 20
  description: BC-Transformer CPU preset (embed 64, 2 layers) on 30 scripted Lift
    demos, low-dim obs, 20 robomimic epochs (2,000 steps)
  card: cards/lift-bct-base.md
  metrics:
  - name: success_rate
    value: 0.9
    episodes: 20
    seed: 1000
    command: guides-pl evaluate --ckpt zoo:lift-bct-base --episodes 20 --workers 1
      --horizon 200 --seed 1000
    ci95:
    - 0.6989663547715128
    - 0.9721335187862319
  files:
  - name: lift-bct-base.ckpt
    url: files/lift-bct-base.ckpt
    size: 1359429
    sha256: fd6307974c1083232288b67e854276a96b2169495ec0e46e4596676f262e5cf5
- name: lift-bct-control
  kind: guidance
  architecture: bc_transformer
  tasks:
  - Lift
  epochs: 25
  description: 'Control arm: lift-bct-base + 5 epochs of the same fine-tune without
    guidance'
  card: cards/lift-bct-control.md
  metrics:
  - name: success_rate
    value: 1.0
    episodes: 20
    seed: 1000
    command: guides-pl evaluate --ckpt zoo:lift-bct-control --episodes 20 --workers
      1 --horizon 200 --seed 1000
    ci95:
    - 0.8388748419471806
    - 1.0
  files:
  - name: lift-bct-control.ckpt
    url: files/lift-bct-control.ckpt
    size: 504928
    sha256: 0daacb2e2f0ed7ec566e7878dfa7adf48eb78f5019e876e53dd74a6ebf77d1d8
- name: lift-bct-guides
  kind: guidance
  architecture: bc_transformer+aem
  tasks:
  - Lift
  epochs: 25
  description: 'GUIDES arm: lift-bct-base, phi frozen, D + AEM (d_aem 8) for E_eta
    = 5 epochs (PAC rule gives 0.87, clamped to min_epochs 5)'
  card: cards/lift-bct-guides.md
  metrics:
  - name: success_rate
    value: 1.0
    episodes: 20
    seed: 1000
    command: guides-pl evaluate --ckpt zoo:lift-bct-guides --instructor zoo:lift-instructor-tiny
      --gate phi --episodes 20 --workers 1 --horizon 200 --seed 1000
    ci95:
    - 0.8388748419471806
    - 1.0
  files:
  - name: lift-bct-guides.ckpt
    url: files/lift-bct-guides.ckpt
    size: 573405
    sha256: 3076b1073f85f56320712be3d05bc0f4e295075c81fd9b9a02be9a640e3d36a9
