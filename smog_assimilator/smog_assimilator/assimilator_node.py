"""assimilator: the central node of the slot protocol (thin node over coordinator.Coordinator).

Publishes /smog/episode_start, /smog/global_state, /smog/rewards, the analysis, variance and
background maps and /diagnostics; subscribes /<drone>/observation and /<drone>/status.
Exits 0 when the schedule (schedule.py: `episodes`, `steps`, evaluation blocks of online
training every `eval_every` steps) is done; with `run_dir`, writes the learning curve there.
With `journal`, every accepted observation and decision is journalled (journal.py) before it
is used, and a restarted assimilator replays the journal through the same methods, publishing
nothing, then re-publishes where it stands and goes on.
"""
import dataclasses
import json
import os
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from smog_common import qos, topics
from smog_common.atomic import write_atomic
from smog_common.convert import map_msg, points
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.mission import check_grid, drone_ids, fields_provider, scenario_of_episode
from smog_common.params import declare
from smog_common.secure import Security
from smog_common.spin import run
from smog_msgs.msg import (
    DroneStatus,
    EpisodeStart,
    GlobalState,
    Observation,
    PollutionMap,
    RewardSplit,
)

from .assimilation import Assimilation, AssimilationConfig
from .coordinator import (
    Coordinator,
    ObservationIn,
    Plausibility,
    position_mismatch,
    status_position_refusal,
)
from .curve import EvalScalars, write_curve
from .journal import Journal
from .params import AssimilatorParams
from .schedule import Schedule

# At a mission's end, the longest wait for every subscriber to acknowledge the last messages
# (a subscriber that is gone, or stopped, never does).
ACK_S = 10.0
LINK_STATES = (DroneStatus.LINK_UNKNOWN, DroneStatus.LINK_OK, DroneStatus.LINK_DEGRADED,
               DroneStatus.LINK_LOST)


class AssimilatorNode(Node):
    def __init__(self):
        super().__init__('assimilator')
        p = declare(self, AssimilatorParams)
        self.config = p.mission()
        self.switch = (p.scenario, p.next_scenario, p.switch_episode)
        self.provider, self.scenario = p.fields, p.scenario
        assimilation = self.assimilation_of(p.scenario, p.background)
        self.ids = drone_ids(self.config.n_drones)
        start = None if p.start_cells == (-1,) else list(p.start_cells)
        self.core = Coordinator(self.grid, assimilation, self.ids, self.config.budget_array(),
                                start_cells=start, seed=p.seed, silence_s=p.silence_s,
                                slot_timeout_s=p.slot_timeout_s, max_missed=p.max_missed,
                                plausibility=Plausibility(p.ppm_max, p.max_ppm_per_m))
        self.refusals = Refusals(self.get_logger(), counts=self.core.counters)
        self.security = Security(self, p.security, p.keystore, self.refusals)
        self.schedule = Schedule(p.schedule(), self.grid.n, self.config.n_drones)
        self.evaluating = False
        self.run_dir, self.walls, self.t0 = p.run_dir, [], time.monotonic()
        self.scalars = None
        if self.run_dir:
            os.makedirs(self.run_dir, exist_ok=True)
            if self.schedule.training:
                self.scalars = EvalScalars(os.path.join(self.run_dir, 'tb', 'assimilator'))
            write_atomic(os.path.join(self.run_dir, 'assimilator_params.json'),
                         json.dumps(dataclasses.asdict(p), indent=1))
        self.altitude, self.linger = p.altitude_m, p.linger_s
        self.summary_path = p.summary_path
        self.summaries = []
        self.replaying = False
        self.last_start = self.last_state = self.last_reward = None
        self.pending_begin = False  # replay ended between two episodes

        signed = self.security.publisher
        self.start_pub = signed(EpisodeStart, topics.EPISODE_START, qos.LATEST)
        self.state_pub = signed(GlobalState, topics.GLOBAL_STATE, qos.EVENTS)
        self.reward_pub = signed(RewardSplit, topics.REWARDS, qos.EVENTS)
        self.analysis_pub = signed(PollutionMap, topics.ANALYSIS, qos.LATEST)
        self.variance_pub = signed(PollutionMap, topics.VARIANCE, qos.LATEST)
        self.background_pub = signed(PollutionMap, topics.BACKGROUND, qos.LATEST)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
        for drone in self.ids:
            qos.subscribe(self, Observation, *self.security.guard(
                f'/{drone}/{topics.OBSERVATION}', 'observation',
                lambda m, d=drone: self.on_observation(m, d)), qos.EVENTS)
            qos.subscribe(self, DroneStatus, *self.security.guard(
                f'/{drone}/{topics.DRONE_STATUS}', 'status',
                lambda m, d=drone: self.on_status(m, d)), qos.STATUS)
        self.publish_background()
        self.create_timer(0.05, self.check_silence)
        if not (p.resend_s >= 0 and np.isfinite(p.resend_s)):
            raise ValueError(f'resend_s must be finite and >= 0 s, got {p.resend_s!r}')
        self.resend_s, self.published_at = p.resend_s, -np.inf
        if p.resend_s > 0:
            self.create_timer(p.resend_s / 4, self.resend_mission_state)
        self.create_timer(p.diagnostics_period_s, self.publish_diagnostics)
        self.finished = False
        # Episode 0 waits for the fleet: every drone heard, every policy (plus `viewers`, e.g.
        # a recorder) subscribed to the global state. A mission can otherwise be over before
        # discovery has finished for a node that started a moment later.
        self.heard_ids = set()
        self.awaited_subscribers = self.config.n_drones + p.viewers
        self.startup_deadline = self._now() + p.startup_timeout_s
        self.started = False
        self.journal = Journal(p.journal) if p.journal else None
        if self.journal is not None and self.journal.recovered.records:
            self.recover()
        else:
            self.startup_timer = self.create_timer(0.05, self.try_start)

    def assimilation_of(self, scenario: str, background: str) -> Assimilation:
        """BLUE over the fields of a scenario: x_b is a dispersion-model run; the provider
        (default: the simulator's) gives it and, in simulation, the truth."""
        provider = self.provider
        fields = fields_provider(provider)(self.config, scenario, background)
        check_grid(fields.grid, self.config.grid, f'the fields of provider {provider!r}')
        if getattr(self, 'grid', fields.grid) != fields.grid:
            raise ValueError(f'scenario {scenario!r} is on another grid')
        self.grid, self.x_b = fields.grid, fields.x_b
        config = AssimilationConfig.from_mission(self.config)
        # The truth, where the provider has one, also measures the maps (MAE, the curve).
        if config.ground_truth and fields.truth is None:
            raise ValueError(f'scheme {self.config.scheme} needs the truth; fields provider '
                             f'{provider!r} gives none')
        return Assimilation(fields.x_b, self.grid.coords, self.config.n_drones, config,
                            truth=fields.truth)

    def publish_background(self):
        self.background_msg = map_msg(self.grid, self.x_b, self._stamp(), z=self.altitude)
        self.background_pub.publish(self.background_msg)

    # -------------------------------------------------------------------- journal
    def _journal(self, kind: str, durable: bool = False, **fields):
        """A record of what the node decided; durable: on disk (fsync) before the node tells
        anyone of it, so that a kill at any point leaves a journal the world agrees with."""
        if self.journal is not None and not self.replaying:
            self.journal.write(kind, **fields)
            if durable:
                self.journal.sync()

    def _publish(self, pub, msg):
        if not self.replaying:
            pub.publish(msg)

    def recover(self):
        """Rebuild the state from the journal through the live path (Coordinator.replay),
        publishing nothing; then say where the mission stands (the latched start, the last
        state) and go on. Drones and policies are keyed and re-send, so what the assimilator
        missed while down comes again."""
        rec, log = self.journal.recovered, self.get_logger()
        if rec.corrupt_bytes:
            log.error(f'journal {self.journal.path}: {rec.reason}; {rec.corrupt_bytes} bytes '
                      f'after record {len(rec.records)} set aside in {self.journal.path}'
                      '.corrupt: going on from the last good record')
        self.replaying = self.started = True

        def begin():  # the journal's record of a start names its kind too
            self.begin()
            return self.evaluating
        self.core.replay(self.journal, self._now(), begin, self.close_slot)
        self.replaying = False
        log.warn(f'recovered from journal {self.journal.path}: {len(rec.records)} records, '
                 f'episode {self.core.episode} step {self.core.step}; going on')
        if self.pending_begin:
            return self.begin()
        for pub, msg in ((self.start_pub, self.last_start), (self.state_pub, self.last_state)):
            if msg is not None:
                pub.publish(msg)
        if self.core.ready():
            self.close_slot()

    # -------------------------------------------------------------------- protocol
    def _stamp(self):
        return self.get_clock().now().to_msg()

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def begin(self):
        nxt = self.schedule.next()
        if nxt is None:
            return self.finish()
        self.evaluating = nxt.evaluation
        scenario = scenario_of_episode(self.core.episode + 1, *self.switch)
        if scenario != self.scenario:  # the plume changed: new truth, new x_b, for everyone
            self.core.assimilation = self.assimilation_of(scenario, '')
            self.scenario = scenario
            self.publish_background()
            self.get_logger().info(f'episode {self.core.episode + 1}: scenario {scenario!r}')
        self.pending_begin, self.last_reward = False, None
        plan = self.core.begin_episode(self._now(), nxt.start_cells)
        self._journal('begin', durable=True, episode=plan.episode,
                      start=plan.start_cells.tolist(), evaluation=nxt.evaluation)
        m = EpisodeStart(episode=plan.episode, drone_ids=list(plan.drone_ids),
                         start_cells=plan.start_cells.tolist(), budgets=plan.budgets.tolist(),
                         evaluation=nxt.evaluation)
        m.header.stamp, m.header.frame_id = self._stamp(), 'map'
        self.last_start = m
        self._publish(self.start_pub, m)
        self.published_at = self._now()
        kind = 'evaluation episode' if nxt.evaluation else 'episode'
        self.get_logger().info(f'{kind} {plan.episode}: start cells {plan.start_cells.tolist()}')

    def finish(self):
        self.finished = True
        self.get_logger().info(f'{self.schedule.episodes} episode(s), {self.schedule.steps} '
                               f'steps done; exiting in {self.linger} s')
        self.create_timer(max(self.linger, 1e-3), self.leave)

    def leave(self):
        # The last state, rewards and maps reach every subscriber still there before the
        # process ends; then spin.run ends at done, without rcl's teardown (see spin.py).
        qos.wait_acked((self.state_pub, self.reward_pub, self.analysis_pub, self.variance_pub,
                        self.start_pub), ACK_S)
        self.done = True

    def try_start(self):
        missing = sorted(set(self.ids) - self.heard_ids)
        subscribers = self.state_pub.get_subscription_count()
        if missing or subscribers < self.awaited_subscribers:
            if self._now() < self.startup_deadline:
                return
            self.get_logger().warn(f'starting without the whole fleet: drones not heard '
                                   f'{missing}, {subscribers} of {self.awaited_subscribers} '
                                   'global-state subscribers')
        self.destroy_timer(self.startup_timer)
        self.started = True
        self.begin()

    def on_status(self, msg: DroneStatus, topic_drone: str):
        if msg.drone_id != topic_drone or msg.link_state not in LINK_STATES:
            return self.refusals.refuse('invalid', 'status', f'drone {msg.drone_id!r}, link '
                                        f'{msg.link_state} on /{topic_drone}/status')
        why = status_position_refusal(self.grid, msg.position.x, msg.position.y)
        if why:
            return self.refusals.refuse('invalid', 'status', f'{msg.drone_id}: {why}')
        # A bridge still talks when its vehicle has gone silent: only a live link is news.
        if msg.link_state != DroneStatus.LINK_OK:
            return
        self.heard_ids.add(msg.drone_id)
        self.core.heard(msg.drone_id, self._now())

    def on_observation(self, msg: Observation, topic_drone: str):
        if self.finished:
            return
        if msg.drone_id != topic_drone:
            self.refusals.refuse('invalid', 'observation',
                                 f'{msg.drone_id!r} on /{topic_drone}/{topics.OBSERVATION}')
            return
        if 0 <= msg.cell < self.grid.n:  # an off-grid cell is the coordinator's to refuse
            why = position_mismatch(self.grid, msg.cell, msg.position.x, msg.position.y,
                                    msg.landed)
            if why:
                return self.refusals.refuse('invalid', 'observation', f'{msg.drone_id} (episode '
                                            f'{msg.episode}, step {msg.step}): {why}')
        o = ObservationIn(msg.drone_id, msg.episode, msg.step, msg.cell, msg.ppm,
                          msg.budget_remaining, msg.landed)
        v = self.core.offer(o, self._now())
        if not v.accepted:
            return self.refusals.log(v.kind, 'observation', v.reason)
        self._journal('obs', o=list(dataclasses.astuple(o)))
        if self.core.ready():
            self.close_slot()

    def check_silence(self):
        if not self.started or self.finished or self.core.ready():
            return
        # Recovered from the journal, it hears the fleet again before it judges silence, as
        # it does before episode 0: the drones' statuses wait for discovery of the new node.
        if self.heard_ids != set(self.ids) and self._now() < self.startup_deadline:
            return
        now, where = self._now(), f'episode {self.core.episode} step {self.core.step}'
        silent = self.core.silent(now)
        if silent:
            self.get_logger().error(f'{where}: no word from {silent} for {self.core.silence_s} '
                                    's: marked lost, the episode goes on without them')
            self.core.mark_lost(silent)
            self._journal('lost', drones=silent)
        overdue = self.core.overdue(now)
        if overdue:
            lost = self.core.skip(overdue)
            self._journal('skip', drones=overdue)
            self.get_logger().error(f'{where}: {overdue} did not report within '
                                    f'{self.core.slot_timeout_s} s: the slot goes on without '
                                    f'them' + (f'; {lost} missed {self.core.max_missed} slots '
                                               'in a row: lost' if lost else ''))
        if self.core.ready():
            self.close_slot()

    def close_slot(self):
        self._journal('close', durable=True, episode=self.core.episode, step=self.core.step)
        out = self.core.close_slot(self._now())
        r = out.result
        stamp = self._stamp()
        if out.step > 0:
            m = RewardSplit(episode=out.episode, step=out.step, scheme=self.config.scheme,
                            team_reward=float(r.team_reward), drone_ids=list(self.ids),
                            rewards=r.rewards.tolist())
            m.header.stamp, m.header.frame_id = stamp, 'map'
            self.last_reward = m
            self._publish(self.reward_pub, m)
        def maps():   # one pair in the state, one to publish alone (each signed apart)
            return (map_msg(self.grid, r.x_a, stamp, z=self.altitude),
                    map_msg(self.grid, r.variance, stamp, 'variance', 'ppm^2', z=self.altitude))
        analysis, variance = maps()
        s = GlobalState(episode=out.episode, step=out.step, drone_ids=list(self.ids),
                        positions=points(self.grid.centre(out.cells), self.altitude),
                        budgets=out.budgets.tolist(), active=out.active.tolist(),
                        lost=self.core.lost.tolist(), analysis=analysis, variance=variance,
                        done=out.done)
        s.header.stamp, s.header.frame_id = stamp, 'map'
        self.last_state = s
        self._publish(self.state_pub, s)
        self.published_at = self._now()
        if not self.replaying:
            analysis, variance = maps()
            self.analysis_pub.publish(analysis)
            self.variance_pub.publish(variance)
        if out.done:
            self.end_episode(out)

    def end_episode(self, out):
        lost = [d for d, gone in zip(self.ids, self.core.lost) if gone]
        summary = {'episode': out.episode, 'steps': out.step, 'scheme': self.config.scheme,
                   'bias': self.config.bias, 'alpha': self.config.alpha,
                   'delta': self.config.delta, 'lost': lost, 'evaluation': self.evaluating,
                   'mean_analysis_ppm': float(np.mean(out.result.x_a)),
                   'mean_variance_ppm2': float(np.mean(out.result.variance))}
        self.summaries.append(summary)
        self.get_logger().info(f'episode {out.episode} done: {json.dumps(summary)}')
        if self.summary_path:
            try:
                with open(self.summary_path, 'w') as f:
                    json.dump(self.summaries, f, indent=1)
            except OSError as e:
                self.get_logger().error(f'could not write the summary: {e}')
        nan, mae = float('nan'), out.result.mae_analysis
        background = self.core.assimilation.mae_background
        row = self.schedule.finished(out.step, nan if mae is None else mae,
                                     nan if background is None else background)
        if row is not None:
            self.walls.append(time.monotonic() - self.t0)
            self.get_logger().info(f'evaluation after {row.step} training steps '
                                   f'({row.episodes} episodes): MAE(x_a) {row.mean:.4g} '
                                   f'+- {row.std:.3g} ppm over {len(row.mae)} episodes')
            if self.run_dir:
                write_curve(self.run_dir, self.schedule.rows, self.walls)
            if self.scalars is not None and not self.replaying:
                self.scalars.add(row)
        elif not self.evaluating and self.schedule.training:
            total = self.schedule.config.steps
            self.get_logger().info(f'training: {self.schedule.steps}'
                                   f'{f"/{total}" if total else ""} steps, '
                                   f'{self.schedule.episodes} episodes')
        if self.replaying:  # the journal's next record says whether an episode began
            self.pending_begin = True
        else:
            self.begin()

    def resend_mission_state(self):
        """A slot that waits may wait for what a listener refused or missed (a stranger on
        the topic, a restart): say where the mission stands again (the background, the start,
        the last reward and state); every listener takes a repeat as a duplicate."""
        now = self._now()
        if not self.started or self.finished or now - self.published_at < self.resend_s:
            return
        self.published_at = now
        self.background_pub.publish(self.background_msg)
        for pub, msg in ((self.start_pub, self.last_start), (self.reward_pub, self.last_reward),
                         (self.state_pub, self.last_state)):
            if msg is not None:
                pub.publish(msg)

    def close(self):
        """Teardown of its own, before the process ends (smog_common/spin.py)."""
        if self.journal is not None:
            self.journal.close()

    def publish_diagnostics(self):
        c = dict(self.core.counters, episode=self.core.episode, step=self.core.step,
                 lost=int(self.core.lost.sum()), signed=self.security.signed)
        self.diag_pub.publish(diagnostics_msg('assimilator', c, self._stamp()))


def main(args=None):
    run(AssimilatorNode, args)


if __name__ == '__main__':
    main()
