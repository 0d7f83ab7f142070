# Ablations of our recipe (models/default.yaml): each reverts one of its
# changes to the authors' setting (the paper recipe of msg_configs/models/m<k>.yaml), or adds
# candidate changes, on a model of our recipe, so that each is paired with that model on the
# same maps and seeds. `arl reproduce --recipe ours --models m3 m3-penalty50 m3-stall30s
# m3-paper-td3 m3-smooth m3-penalty50-smooth --seeds 1` trains and evaluates the M3 ones beside
# M3 (250k steps at the quarter budget); `--models m4 m4-penalty50-smooth` the M4 one beside M4
# (500k).
# Each entry: model (m1-m4, the run it changes), description, and overrides merged into that
# model's config after the recipe's own (any field of a model file). The shipped default
# policy is the m3-penalty50 run, static (docs/results.md).
m3-penalty50:
  model: m3
  description: M3 of our recipe with the authors' -50 terminal penalties
  overrides:
    scenario_overrides:
      reward: {out_of_road: -50.0, crash_vehicle: -50.0, crash_object: -50.0}
m3-stall30s:
  model: m3
  description: M3 of our recipe with the paper recipe's 30 s stall timeout instead of 10 s
  overrides:
    scenario_overrides:
      episode: {max_stall_steps: 300}
m3-paper-td3:
  model: m3
  description: M3 of our recipe with the authors' TD3 (400-300 networks, batch 500, Adam 1e-3)
  overrides:
    td3: {hidden: [400, 300], batch_size: 500, lr: 0.001}
m3-smooth:
  model: m3
  description: M3 of our recipe with a steering-rate penalty (1.0 per unit of |Δsteering|)
  overrides:
    scenario_overrides:
      reward: {steering_rate: 1.0}
m3-penalty50-smooth:
  model: m3
  description: the default's recipe (M3 of our recipe with the authors' -50 terminal penalties) with the steering-rate penalty (1.0)
  overrides:
    scenario_overrides:
      reward: {out_of_road: -50.0, crash_vehicle: -50.0, crash_object: -50.0, steering_rate: 1.0}
m4-penalty50-smooth:
  model: m4
  description: M4 of our recipe with the authors' -50 terminal penalties and the steering-rate penalty (1.0), a smoother default's candidate
  overrides:
    scenario_overrides:
      reward: {out_of_road: -50.0, crash_vehicle: -50.0, crash_object: -50.0, steering_rate: 1.0}
