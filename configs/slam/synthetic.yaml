# Synthetic rooms of `neslam synth` (TUM layout, noisy + clean depth, GT mesh).
inherit: default.yaml
dataset: synthetic
mapping:
  window: 5
