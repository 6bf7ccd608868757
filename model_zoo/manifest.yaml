# guides-pl model zoo. Schema: model_zoo/README.md; validated by guides_pl.zoo.manifest.
schema_version: 1
entries:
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
- name: lift-instructor-tiny
  kind: instructor
  architecture: tiny-llava
  tasks:
  - Lift
  epochs: 8
  description: Tiny LLaVA (random init, trained fully, configs/instructor/tiny_lift.yaml)
    on kinematic labels of 35 scripted Lift demos, 32x32 agentview; 5 more demos held
    out
  card: cards/lift-instructor-tiny.md
  metrics:
  - name: verb_accuracy
    value: 0.8997
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data lift40_img.hdf5 --test-demos
      5 --save-dir lift_L1
    held_out_demos: 5
    held_out_steps: 369
    train_demos: 35
    data_command: guides-pl collect --task Lift --episodes 40 --out lift40_img.hdf5
      --cameras agentview --image-size 32 --workers 1
  - name: confidence_right_mean
    value: 0.9846
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data lift40_img.hdf5 --test-demos
      5 --save-dir lift_L1
    data_command: guides-pl collect --task Lift --episodes 40 --out lift40_img.hdf5
      --cameras agentview --image-size 32 --workers 1
  - name: confidence_wrong_mean
    value: 0.9465
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data lift40_img.hdf5 --test-demos
      5 --save-dir lift_L1
    data_command: guides-pl collect --task Lift --episodes 40 --out lift40_img.hdf5
      --cameras agentview --image-size 32 --workers 1
  files:
  - name: lift-instructor-tiny.tar.gz
    url: files/lift-instructor-tiny.tar.gz
    size: 2803293
    sha256: caa2cb08c108b5c2e59268c54ab3787db0b0b57c0e84ae3272f9507b414c52bb
- name: can-instructor-tiny
  kind: instructor
  architecture: tiny-llava
  tasks:
  - PickPlaceCan
  epochs: 8
  description: Tiny LLaVA (random init, trained fully, configs/instructor/tiny_can.yaml)
    on kinematic labels of 25 scripted PickPlaceCan demos, 32x32 agentview; 5 more
    demos held out
  card: cards/can-instructor-tiny.md
  metrics:
  - name: verb_accuracy
    value: 0.8008
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data can30_img.hdf5 --config
      configs/instructor/tiny_can.yaml --test-demos 5 --save-dir can_C1
    data_command: guides-pl collect --task PickPlaceCan --episodes 30 --out can30_img.hdf5
      --cameras agentview --image-size 32 --workers 1
    held_out_demos: 5
    held_out_steps: 999
    train_demos: 25
  - name: confidence_right_mean
    value: 0.9767
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data can30_img.hdf5 --config
      configs/instructor/tiny_can.yaml --test-demos 5 --save-dir can_C1
    data_command: guides-pl collect --task PickPlaceCan --episodes 30 --out can30_img.hdf5
      --cameras agentview --image-size 32 --workers 1
  - name: confidence_wrong_mean
    value: 0.9557
    episodes: 5
    seed: 0
    command: python3 benchmarks/instructor_quality.py --data can30_img.hdf5 --config
      configs/instructor/tiny_can.yaml --test-demos 5 --save-dir can_C1
    data_command: guides-pl collect --task PickPlaceCan --episodes 30 --out can30_img.hdf5
      --cameras agentview --image-size 32 --workers 1
  files:
  - name: can-instructor-tiny.tar.gz
    url: files/can-instructor-tiny.tar.gz
    size: 2803832
    sha256: 24f497cbf9804638c56215784f8a016241a66bf7eb53fea011814653e0c99bab
- name: lift-blind-bct-base
  kind: base-policy
  architecture: bc_transformer
  tasks:
  - Lift
  epochs: 150
  description: 'The Lift headline''s blind base (issue 30): BC-Transformer CPU preset
    on 40 of 60 scripted Lift demos, proprioception only (EEF pose + gripper), 150
    robomimic epochs'
  card: cards/lift-blind-bct-base.md
  metrics:
  - name: success_rate
    value: 0.64
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:lift-blind-bct-base --episodes 50 --seed
      7000 --horizon 200 --workers 2
    ci95:
    - 0.5014101687611269
    - 0.7586125034815326
  files:
  - name: lift-blind-bct-base.ckpt
    url: files/lift-blind-bct-base.ckpt
    size: 1350537
    sha256: e50a787a1816358f19c11634d37bf702aee66a0c40aad220d934aaec202199ad
- name: lift-blind-bct-control
  kind: guidance
  architecture: bc_transformer
  tasks:
  - Lift
  epochs: 165
  description: 'The seed''s control of the Lift headline, training seed 0: lift-blind-bct-base
    + 15 epochs, all parameters, the base optimizer, no guidance'
  card: cards/lift-blind-bct-control.md
  metrics:
  - name: success_rate
    value: 0.64
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:lift-blind-bct-control --guidance none
      --episodes 50 --seed 7000 --horizon 200 --workers 2
    ci95:
    - 0.5014101687611269
    - 0.7586125034815326
  files:
  - name: lift-blind-bct-control.ckpt
    url: files/lift-blind-bct-control.ckpt
    size: 1353101
    sha256: 43126edb77cfc251112a7c571e3c28ea1964ef819e0455943ad5ddef54f208c0
- name: lift-blind-bct-guides
  kind: guidance
  architecture: bc_transformer
  tasks:
  - Lift
  epochs: 165
  description: 'GUIDES of the Lift headline, training seed 0: lift-blind-bct-base,
    phi frozen, g at the transformer output, D + psi 15 epochs; queried with lift-blind-instructor-tiny'
  card: cards/lift-blind-bct-guides.md
  metrics:
  - name: success_rate
    value: 0.62
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:lift-blind-bct-guides::model_zoo/cards/lift-blind-bct-guides.options.yaml
      --episodes 50 --seed 7000 --horizon 200 --workers 2
    ci95:
    - 0.4815044693099298
    - 0.7413721068980641
  files:
  - name: lift-blind-bct-guides.ckpt
    url: files/lift-blind-bct-guides.ckpt
    size: 589403
    sha256: 892ac09e74e9b8a1974b61bbb618da4f8841a13ddffc1176feac63f046272b7d
- name: lift-blind-instructor-tiny
  kind: instructor
  architecture: tiny-llava
  tasks:
  - Lift
  epochs: 20
  description: 'The Lift headline''s Instructor (issue 30): tiny LLaVA trained fully
    on the direction labels (kinematic-v1-dir) of 60 scripted Lift demos, 32x32 agentview;
    vocabulary from its training labels'
  card: cards/lift-blind-instructor-tiny.md
  metrics:
  - name: instruction_agreement_on_policy
    value: 0.398
    episodes: 150
    seed: 7000
    command: guides-pl experiment --config configs/experiments/headline_lift.yaml
      --arms guides
  files:
  - name: lift-blind-instructor-tiny.tar.gz
    url: files/lift-blind-instructor-tiny.tar.gz
    size: 2813930
    sha256: 8a932ede704fed2d5867c1fbc19361274f801329c9b547ec65c3e7a6988e43e1
- name: can30-bct-base
  kind: base-policy
  architecture: bc_transformer
  tasks:
  - PickPlaceCanNarrow
  epochs: 150
  description: 'The can headline''s base (issue 30): BC-Transformer CPU preset on
    30 of 80 scripted PickPlaceCanNarrow demos, with the object pose, 150 robomimic
    epochs, robomimic''s linear schedule to 0.1x'
  card: cards/can30-bct-base.md
  metrics:
  - name: success_rate
    value: 0.46
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:can30-bct-base --episodes 50 --seed 7000
      --horizon 400 --workers 2
    ci95:
    - 0.3296965219222435
    - 0.5960112860084252
  files:
  - name: can30-bct-base.ckpt
    url: files/can30-bct-base.ckpt
    size: 1363269
    sha256: 064d1b04a03a52502844b646dbc9f3a4e4c3bd675e08ccb98376023cb91f92cc
- name: can30-bct-control
  kind: guidance
  architecture: bc_transformer
  tasks:
  - PickPlaceCanNarrow
  epochs: 165
  description: 'The seed''s control of the can headline, training seed 0: can30-bct-base
    + 15 epochs, all parameters, the base optimizer and schedule, no guidance'
  card: cards/can30-bct-control.md
  metrics:
  - name: success_rate
    value: 0.44
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:can30-bct-control --guidance none --episodes
      50 --seed 7000 --horizon 400 --workers 2
    ci95:
    - 0.3116219921125717
    - 0.5769397197834314
  files:
  - name: can30-bct-control.ckpt
    url: files/can30-bct-control.ckpt
    size: 1365897
    sha256: bae1b31383d06d4dc9f6e3a2edc827ac4e9f9d3dd8db25f32fd591d2c7976882
- name: can30-bct-guides
  kind: guidance
  architecture: bc_transformer
  tasks:
  - PickPlaceCanNarrow
  epochs: 165
  description: 'GUIDES arm of the can headline, training seed 0: phi frozen, g at
    the transformer output, D + psi 15 epochs; queried with can30-instructor-tiny-raug'
  card: cards/can30-bct-guides.md
  metrics:
  - name: success_rate
    value: 0.8
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:can30-bct-guides::model_zoo/cards/can30-bct-guides.options.yaml
      --episodes 50 --seed 7000 --horizon 400 --workers 2
    ci95:
    - 0.6696289406777458
    - 0.8875624998422389
  files:
  - name: can30-bct-guides.ckpt
    url: files/can30-bct-guides.ckpt
    size: 594775
    sha256: f1056c7505c4a85b8ffd6a03f922a6d6c8d0b41907b2286d539f4010de657d30
- name: can30-instructor-tiny-raug
  kind: instructor
  architecture: tiny-llava
  tasks:
  - PickPlaceCanNarrow
  epochs: 8
  description: 'The can headline''s Instructor (issues 30, 34): tiny LLaVA trained
    fully on the direction labels of 80 scripted PickPlaceCanNarrow demos, half its
    prompts with 2 retrieved examples; vocabulary from its training labels'
  card: cards/can30-instructor-tiny-raug.md
  metrics: []
  files:
  - name: can30-instructor-tiny-raug.tar.gz
    url: files/can30-instructor-tiny-raug.tar.gz
    size: 2814192
    sha256: 72de994f76f2c7c82a79dc49e2ccab96ed9272b2fb0d03e81f56608d8fe37042
- name: stack40-bct-base
  kind: base-policy
  architecture: bc_transformer
  tasks:
  - StackNarrow
  epochs: 100
  description: 'The stack headline''s base (issue 30): BC-Transformer CPU preset on
    40 of 80 scripted StackNarrow demos, with the object pose, 100 robomimic epochs,
    robomimic''s linear schedule to 0.1x'
  card: cards/stack40-bct-base.md
  metrics:
  - name: success_rate
    value: 0.2
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:stack40-bct-base --episodes 50 --seed 7000
      --horizon 300 --workers 2
    ci95:
    - 0.11243750015776106
    - 0.33037105932225413
  files:
  - name: stack40-bct-base.ckpt
    url: files/stack40-bct-base.ckpt
    size: 1370757
    sha256: d71cc60636a1c4278f59fffb949e5a55e55edf41379130b01078c6a8f39e7ea6
- name: stack40-bct-control
  kind: guidance
  architecture: bc_transformer
  tasks:
  - StackNarrow
  epochs: 110
  description: 'The seed''s control of the stack headline, training seed 0: stack40-bct-base
    + 10 epochs, all parameters, the base optimizer and schedule, no guidance'
  card: cards/stack40-bct-control.md
  metrics:
  - name: success_rate
    value: 0.34
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:stack40-bct-control --guidance none --episodes
      50 --seed 7000 --horizon 300 --workers 2
    ci95:
    - 0.22436949222500085
    - 0.47846173949767395
  files:
  - name: stack40-bct-control.ckpt
    url: files/stack40-bct-control.ckpt
    size: 1373385
    sha256: 334491bc5b5b38c793058d983c5099318a80eacefc1f32e5eb77129d5c0848f8
- name: stack40-instructor-tiny-raug
  kind: instructor
  architecture: tiny-llava
  tasks:
  - StackNarrow
  epochs: 8
  description: 'The stack headline''s Instructor (issues 30, 34): tiny LLaVA trained
    fully on the direction labels of 80 scripted StackNarrow demos, half its prompts
    with 2 retrieved examples; vocabulary from its training labels'
  card: cards/stack40-instructor-tiny-raug.md
  metrics: []
  files:
  - name: stack40-instructor-tiny-raug.tar.gz
    url: files/stack40-instructor-tiny-raug.tar.gz
    size: 2814179
    sha256: 6350718937402cbd46683cdefe7872a69d37539637750cb353a54ef1bf7ead83
- name: stack40-bct-guides
  kind: guidance
  architecture: bc_transformer
  tasks:
  - StackNarrow
  epochs: 110
  description: 'GUIDES arm of the stack headline, training seed 0: phi frozen, g at
    the tokens, D + psi (10x D''s rate) 10 epochs; queried with stack40-instructor-tiny-raug'
  card: cards/stack40-bct-guides.md
  metrics:
  - name: success_rate
    value: 0.66
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:stack40-bct-guides::model_zoo/cards/stack40-bct-guides.options.yaml
      --episodes 50 --seed 7000 --horizon 300 --workers 2
    ci95:
    - 0.521538260502326
    - 0.7756305077749992
  files:
  - name: stack40-bct-guides.ckpt
    url: files/stack40-bct-guides.ckpt
    size: 1414599
    sha256: 5ed68572d62e085f78b0a9f5ddee84b66126efb67f4ce7e0a17088ebfe7ed396
- name: lift-blind-instructor-tiny-dagger
  kind: instructor
  architecture: tiny-llava
  tasks:
  - Lift
  epochs: 4
  description: 'The Lift headline''s DAgger Instructor (issue 30, item 6): lift-blind-instructor-tiny
    fine-tuned 4 epochs on the 60 Lift demos plus 40 episodes of the blind base policy''s
    own states labeled by the expert oracle (kinematic-v1-dir); the starting Instructor''s
    vocabulary'
  card: cards/lift-blind-instructor-tiny-dagger.md
  metrics:
  - name: instruction_agreement_on_policy
    value: 0.746
    episodes: 150
    seed: 7000
    command: guides-pl experiment --config configs/experiments/headline_lift.yaml
      --seeds 0 1 2 --arms guides guides_dagger
  - name: instruction_exact_agreement_on_policy
    value: 0.512
    episodes: 150
    seed: 7000
    command: guides-pl experiment --config configs/experiments/headline_lift.yaml
      --seeds 0 1 2 --arms guides guides_dagger
  - name: success_rate
    value: 0.66
    episodes: 50
    seed: 7000
    command: guides-pl evaluate --ckpt zoo:lift-blind-bct-guides::model_zoo/cards/lift-blind-instructor-tiny-dagger.options.yaml
      --episodes 50 --seed 7000 --horizon 200 --workers 2
    ci95:
    - 0.521538260502326
    - 0.7756305077749992
  files:
  - name: lift-blind-instructor-tiny-dagger.tar.gz
    url: files/lift-blind-instructor-tiny-dagger.tar.gz
    size: 2817942
    sha256: e005afc6fc3294bde4594c5c8f5bb1ea7736d50fff91100a05ce72327b9bb746
