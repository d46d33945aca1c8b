"""World process of the multi-process mission: obstacle truth (eq. 17 constant velocity, from the
scenario), the ISAC echo of every UAV, truth recording and the collision referee.

Per cycle ``k`` (lockstep: after the launcher's TICK(k)): wait for the STATE(k) of every
present companion; the UAV positions of those states are the truth the radio sees (SITL
navigation is exact: the autopilot's own position; with navigation errors, issue 15, the truth that
companions publish from SIM_STATE on ``uav/<id>/truth``). On sensing cycles, for each UAV and
each active obstacle inside the DM-RS unambiguous region, synthesise the channel matrix
(eq. 26/31, :func:`sitl.scene.formation_echoes`, the same call as the in-process runner) and
publish it as ECHO(k) on ``world/echo/<id>`` (K = 0 matrices when it sees nothing). Randomness:
``companion.seeds.stream(seed, "echo", k)`` per cycle, UAVs in id order: same seed, same echoes,
whatever the arrival order. Label-free sensing (issue 14, ``[sensing] labels = "label-free"``):
instead, ONE scene channel per present UAV, the sum of every reflector in view (obstacles,
the other UAVs, clutter; :func:`sitl.mission.labelfree.scene_echo`, the in-process runner's call),
published as a scene ECHO (no labels). Then DONE(k). On the stop tick it writes ``world.npz`` (truth) and
``world.json`` (referee events) into ``--run-dir``.

Referee (:mod:`sitl.referee`, the one referee, also used by the metrics of every record): collision
if a UAV comes within ``obstacle radius + UAV half span`` of an obstacle, checked on the
straight-line relative motion between consecutive cycles (closest approach within the segment),
inter-UAV minimum distance, and ground impact: a UAV below ``GROUND_IMPACT_AGL_M`` above the
terrain (a terminal ``ground-impact`` event for it).
"""

from __future__ import annotations


import numpy as np

from companion import events as ev
from companion.isac.dmrs import DmrsConfig
from companion.lifecycle import hard_exit, run_guarded
from companion.linkfaults import mavlink_impairment
from companion.mesh import codec
from companion.mesh.proc import MeshProcess, add_common_args
from companion.usage import UsageParser, guarded
from sitl.referee import (GROUND_IMPACT_AGL_M, ObstacleMotion, collision_distance_m, ground_impacts,
                          step_obstacle_distances)
from sitl.echo import KIND_OBSTACLE
from sitl.mission.labelfree import scene_echo
from sitl.scene import echo_rng, formation_echoes, obstacle_truth, radio_biases


class World(MeshProcess):
    def __init__(self, args) -> None:
        super().__init__("world", 1, args)
        self.config = DmrsConfig.paper_table1()
        self.sense_every = int(round(self.scn.sensing.period_s / self.scn.dt_s))
        self.labelfree = self.scn.sensing.labels == "label-free"
        self.subscribe(self.keys.state("*"))
        self.subscribe(self.keys.tick)
        self.alive()
        ids = self.scn.uav_ids
        self.col = {u: i for i, u in enumerate(ids)}
        self.half_span = np.array([u.half_span_m for u in self.scn.uavs])
        obs = self.scn.obstacles
        self.collision_m = collision_distance_m([o.radius_m for o in obs], self.half_span)
        self.motion = ObstacleMotion.of([o.velocity_enu_mps for o in obs] or np.zeros((0, 3)),
                                        [o.appear_s for o in obs], [o.disappear_s for o in obs])
        self.rows: dict[str, list] = {k: [] for k in ("time_s", "uav_pos_enu_m", "uav_vel_enu_mps",
                                                       "obstacle_pos_enu_m", "obstacle_dist_m", "echo_count")}
        # issue 15: the air data of the STATEs, the air-mass leader's input (the replay's, sitl.mission.replay)
        self.air_rows = self.scn.leader.speed_reference == "air"
        if self.air_rows:
            self.rows.update(uav_airspeed_mps=[], uav_yaw_rad=[])
        self.min_obstacle_m = np.full((len(self.scn.obstacles), len(ids)), np.inf)
        self.min_inter_uav_m = np.inf
        self.collision = False
        #: UAV ids that hit the ground (terminal: no further referee events for them)
        self.grounded: set[int] = set()
        self._prev = None
        # issue 8: where a UAV's MAVLink telemetry is impaired its STATE is the companion's belief; the
        # referee uses the companion's unimpaired telemetry (key uav/<id>/truth) instead
        links = self.scn.link_impairments
        self.truth_uids = {u for u in ids if mavlink_impairment(links, u, "to_companion") is not None}
        if self.scn.environment.has_navigation_error:   # issue 15: STATE is the estimate, truth = SIM_STATE
            self.truth_uids = set(ids)
        if self.truth_uids:
            self._truth_sub = self.node.session.declare_subscriber(f"{self.keys.base}/uav/*/truth",
                                                                   self._on_truth)

    def _on_truth(self, sample) -> None:
        """A TRUTH sample (a StateMsg on ``uav/<id>/truth``): validated, else dropped and counted."""
        try:
            key = str(sample.key_expr)
            uid = int(key.split("/")[-2])
            msg = codec.decode(sample.payload.to_bytes())
            if not isinstance(msg, codec.StateMsg) or msg.uav_id != uid:
                raise ValueError(f"truth payload on {key} is not the StateMsg of UAV {uid}")
        except Exception as exc:
            self.node.counter.drop(f"truth: {exc}")
            return
        self.inbox.put("truth", msg.cycle, uid, msg)

    def with_truth(self, k: int, states: dict, wait_s) -> dict:
        if not self.truth_uids:
            return states
        truth, _ = self.wait("truth", k, lambda: self.companions() & self.truth_uids & set(states), wait_s)
        return {**states, **{u: m for u, m in truth.items() if u in states}}

    def cycle(self, k: int, t: float, states: dict[int, codec.StateMsg]) -> None:
        scn = self.scn
        P = len(scn.uav_ids)
        pos = np.full((P, 3), np.nan)
        vel = np.full((P, 3), np.nan)
        for u, s in states.items():
            pos[self.col[u]] = s.position_enu_m
            vel[self.col[u]] = s.velocity_enu_mps
        obs = obstacle_truth(scn, t)
        opos = np.full((len(scn.obstacles), 3), np.nan)
        for tr in obs:
            opos[tr.index] = tr.position_enu_m
        # referee (sitl.referee: the same functions the metrics of every record use)
        dist = np.linalg.norm(opos[:, None, :] - pos[None, :, :], axis=2)
        prev_pos, prev_opos, prev_t = self._prev if self._prev is not None else (None, None, None)
        dist_seg = step_obstacle_distances(prev_pos, prev_opos, pos, opos, prev_t, t, self.motion)
        with np.errstate(invalid="ignore"):
            self.min_obstacle_m = np.fmin(self.min_obstacle_m, dist_seg)
            hit = np.argwhere(dist_seg < self.collision_m)
        for j, i in hit:
            if int(scn.uav_ids[i]) in self.grounded:
                continue
            self.collision = True
            self.events.append(ev.Collision(t, scn.obstacles[j].name, int(scn.uav_ids[i]),
                                            float(dist_seg[j, i])).as_dict())
        for i in ground_impacts(pos, GROUND_IMPACT_AGL_M):
            uid = int(scn.uav_ids[i])
            if uid not in self.grounded:            # terminal for that UAV: reported once
                self.grounded.add(uid)
                self.events.append(ev.GroundImpact(t, uid, float(pos[i, 2])).as_dict())
        ok = np.all(np.isfinite(pos), axis=1)
        if ok.sum() > 1:
            q = pos[ok]
            dd = np.linalg.norm(q[:, None] - q[None], axis=2)
            dd[np.diag_indices_from(dd)] = np.inf
            self.min_inter_uav_m = min(self.min_inter_uav_m, float(dd.min()))
        self._prev = (pos, opos, t)
        # echoes
        n_echo = np.zeros(P, dtype=np.int64)
        if k % self.sense_every == 0:
            present = sorted(states)
            rows = [self.col[u] for u in present]
            if self.labelfree and present:          # issue 14: one unlabelled scene channel per UAV
                scene = scene_echo(scn, self.config, k, pos[rows], vel[rows], obs)
                seen = (scene.present & (scene.kind == KIND_OBSTACLE)).sum(axis=1)
                for i, u in enumerate(present):
                    n_echo[self.col[u]] = int(seen[i])
                    self.node.publish(self.keys.echo(u), codec.EchoMsg(u, k, t, (), scene.channels[i:i + 1],
                                                                       scene=True))
                present = []
            rb, vb = radio_biases(scn)
            ech = formation_echoes(scn, self.config, pos[rows], vel[rows], obs, echo_rng(scn.seed, k),
                                   rb[rows], vb[rows]) if present else []
            for u, (idx, ch) in zip(present, ech):
                n_echo[self.col[u]] = len(idx)
                self.node.publish(self.keys.echo(u), codec.EchoMsg(u, k, t, tuple(idx), ch))
        for name, v in (("time_s", t), ("uav_pos_enu_m", pos), ("uav_vel_enu_mps", vel),
                        ("obstacle_pos_enu_m", opos), ("obstacle_dist_m", dist), ("echo_count", n_echo)):
            self.rows[name].append(v)
        if self.air_rows:
            air = np.full((2, P), np.nan)
            for u, s in states.items():
                air[:, self.col[u]] = (np.nan if s.airspeed_mps is None else s.airspeed_mps, s.yaw_rad)
            self.rows["uav_airspeed_mps"].append(air[0])
            self.rows["uav_yaw_rad"].append(air[1])

    def save(self) -> None:
        summary = {"collision": self.collision, "events": self.events,
                   "min_obstacle_distance_m": {o.name: dict(zip(map(str, self.scn.uav_ids),
                                                                 map(float, self.min_obstacle_m[j])))
                                               for j, o in enumerate(self.scn.obstacles)},
                   "min_inter_uav_m": float(self.min_inter_uav_m)}
        self.write_record("world", {"uav_ids": np.asarray(self.scn.uav_ids),
                                    "obstacle_names": np.asarray([o.name for o in self.scn.obstacles])}, summary)

    def run(self) -> int:
        return self.run_cycles(lambda k, t, states, wait_s: self.cycle(k, t, self.with_truth(k, states, wait_s)))


def main(argv: list[str] | None = None) -> int:
    ap = add_common_args(UsageParser(prog="skyweave-world", description=__doc__.split("\n\n")[0]))
    return guarded(lambda: _main(ap, argv))


def _main(ap, argv) -> int:
    args = ap.parse_args(argv)
    return run_guarded("world", lambda: World(args).run())


if __name__ == "__main__":
    hard_exit(main())
