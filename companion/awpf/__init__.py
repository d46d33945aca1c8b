"""AWPF: DDPG path following with the adaptive-weight reward (paper Section IV-A, VI-A).

Modules
-------
* :mod:`companion.awpf.rewards`     - eq. (13), (14), (19), (64), (65) and the FWPF reference rewards (pure).
* :mod:`companion.awpf.paths`       - seeded smooth 3-D virtual-leader curves and eq. (10)-(12) VFTs.
* :mod:`companion.awpf.observation` - the paper's 13-vector state, normalised (pure numpy).
* :mod:`companion.awpf.env`         - Gymnasium environments (single UAV; formation for FWPF-d-F).
* :mod:`companion.awpf.networks`    - actor / critic (importable without the trainer).
* :mod:`companion.awpf.train`       - the DDPG trainer (one file, CleanRL style).
* :mod:`companion.awpf.policy`      - loader of the shipped actors (manifest + checksum), inference only.
* :mod:`companion.awpf.evaluate`    - evaluation: following-phase error, convergence, formations.

The companion flies a shipped policy with::

    from companion.awpf.policy import load_policy
    pol = load_policy("fixedwing")              # validated against policies/manifest.json
    v_cmd_enu_mps = pol.command(pos_enu_m, vel_enu_mps, vft_enu_m, leader_vel_enu_mps)
"""
