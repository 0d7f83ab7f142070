# Parameters of the sim_bridge node (arl_sim_bridge/bridge_node.py declares and documents them).
/**/sim_bridge:
  ros__parameters:
    scenario: s1          # a name in msg_configs/scenarios or a YAML path
    seed: 0               # seed of the first episode; later episodes continue its generator
    held_out: false       # true: arl eval's episodes in order (map 100000 + n, reset seed seed + n)
    mode: lockstep        # lockstep | realtime
    rate: 10.0            # realtime step rate [Hz]
    cmd_timeout: 1.0      # lockstep: repeat the frame after this wait; realtime: stale command [s]
    episode_limit: 0      # stop after this many episodes (0: never)
    markers_every: 10     # /arl/viz/markers every N steps (0: episode start only)
    min_frame_subscribers: 1  # lockstep starts when each frame topic has this many (+1: recorder)
    min_step_subscribers: 1   # ... and /arl/episode/step this many (+1 per listener)
    min_outcome_subscribers: 1  # at the episode limit, wait (5 s max) for this many outcome listeners
