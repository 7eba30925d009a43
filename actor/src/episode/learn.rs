//! The learning robot's loop: episodes until the budget or a signal, the
//! goal cycle, the weights between episodes, auto-nav and auto-grasp before
//! each episode, delivery of its transitions, the scene put back when the
//! object is stuck, and the reset requests of a task with a resetting
//! robot. What happens within an episode is in `steps.rs`; what differs
//! between tasks is asked of its [`Task`].

use std::time::{Duration, Instant};

use learner::frames::FrameStacker;
use learner::nets::encoder::ObsBatch;
use nalgebra::Vector2;
use parry2d::shape::Cuboid;
use protocol::pb::reward as rpb;
use protocol::{Command, HandPose, Pose2, wrap_angle};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shm_schemas::{
    CycleChannel, LoanedPayload, Redelivery, TransitionFlags, TransitionHeader,
    TransitionPublisher, TransitionSendError, Transport,
};

use super::eval::success_rate;
use super::links::{LoopError, bridge_err};
use super::map::{free_pose_facing, wait_pose, with_object};
use super::observation::{body_of, hand_of};
use super::rig::Rig;
use super::summary::Summary;
use super::task::{Hold, Task};
use crate::control::GoalCycle;
use crate::handshake::{ResetAnswer, ResetRequest, request_reset};
use crate::pace::Pacer;
use crate::planning::{CollisionMap, Obstacle};
use crate::policy::ActingPolicy;

/// Everything the learning robot's loop needs.
#[derive(Debug)]
pub struct LearnLoop<'a> {
    /// The task: which task the robot practises.
    pub task: Box<dyn Task>,
    /// The robot: connections, `[actor]` section, action scale.
    pub rig: Rig,
    /// Steps per episode.
    pub horizon: u32,
    /// Action length.
    pub action_dim: usize,
    /// Goals of the goal cycle (`[task] goals`).
    pub goal_poses: Vec<[f64; 3]>,
    /// The learner transport.
    pub transport: &'a Transport,
    /// Where transitions go (none in eval).
    pub publisher: Option<TransitionPublisher>,
    /// Waits for the learner to hold the update-to-data ratio (none in
    /// eval, or with `wait_for_learner = "never"`).
    pub pacer: Option<Pacer>,
    /// What was sent and is not yet durable at the learner, sent again to
    /// a learner that restarted (none in eval).
    pub redelivery: Option<Redelivery>,
    /// The reset handshake (sweeping with a resetting robot).
    pub cycle: Option<CycleChannel>,
    /// The policy.
    pub policy: Option<ActingPolicy>,
    /// Evaluate instead of training: deterministic policy, nothing sent.
    pub eval: bool,
    /// Stop after this many episodes.
    pub episodes: Option<u64>,
    /// The actor id (its episodes' random draws are seeded with it).
    pub actor_id: u32,
    /// The other robots, to plan around.
    pub others: Vec<String>,
    /// The object's last estimated state.
    pub last_object: Option<rpb::ObjectState>,
    /// The pixel profile's frames (None: the state profile).
    pub pixels: Option<PixelObservation>,
    /// Whether the vector observation gives the object's estimated state
    /// (false in the `proprio` profile).
    pub sees_object: bool,
    /// Where each episode's record goes (`episodes-<robot>.jsonl`).
    pub records: Option<super::record::EpisodeLog>,
    /// The run's rerun recording (none: nothing recorded).
    pub recorder: Option<crate::recording::Recorder>,
    /// The run folder evaluation videos go to (`videos/` in it; none: no
    /// videos).
    pub videos: Option<std::path::PathBuf>,
}

/// The pixel profile on the acting side: which frames each transition
/// carries and the policy's frame stacks.
#[derive(Debug, Clone)]
pub struct PixelObservation {
    /// Sources and sizes, as the learner was configured.
    pub layout: shm_schemas::FrameLayout,
    /// Frames per per-step source in the policy's input.
    pub frame_stack: usize,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum End {
    Done { success: bool },
    NoReward,
    Skipped,
}

/// How far from the object the sweeper waits while the resetting robot
/// picks it up, metres: the other robot's footprint and reach fit between.
const CLEAR_OF_RESET_M: f64 = 2.2;
/// How far aside from the resetting robot's way to the object the sweeper
/// waits, metres (both footprints' half widths, the margins and slack).
const ASIDE_M: f64 = 1.5;

/// Where to grasp the object from.
struct PreGrasp {
    /// The free pose to stand at.
    stand: Pose2,
    /// The grip point.
    grip: [f64; 3],
    /// How far `stand` is turned from the approach's ideal pose, radians.
    turned: f64,
    /// The map to walk there over (the object and the other robots in it).
    map: CollisionMap,
}

/// Whether two grip points are the same part, for trying another first
/// after a failed grasp (within the grasp's own tolerance).
fn near_grip(a: &[f64; 3], b: &[f64; 3]) -> bool {
    (a[0] - b[0]).hypot(a[1] - b[1]) < 0.3
}

/// What one look for the object found.
#[derive(Debug)]
enum Sighting {
    /// The reward server stays away.
    Away,
    /// This attempt is over: the object is not in view (the robot turned
    /// to look), or the task first put it right.
    Again,
    /// The object's estimate, and the robot's body pose.
    Seen(rpb::ObjectState, Pose2),
}

/// The run's episode counts.
#[derive(Debug, Default)]
struct Tally {
    episode: u64,
    successes: u64,
    attempts: u64,
    /// Skipped episodes since the last practised one (or intervention).
    skipped_in_a_row: u32,
    /// Failed resets since the last successful one (or intervention).
    failed_resets_in_a_row: u32,
}

impl Tally {
    /// Whichever of the two runs of bad luck is longer.
    fn stuck_in_a_row(&self) -> u32 {
        self.skipped_in_a_row.max(self.failed_resets_in_a_row)
    }

    /// Counts the answer to a reset request.
    fn reset_answered(&mut self, done: bool) {
        self.failed_resets_in_a_row = if done {
            0
        } else {
            self.failed_resets_in_a_row + 1
        };
    }
}

impl LearnLoop<'_> {
    /// Runs episodes until the budget or a signal.
    pub fn run(&mut self, summary: &mut Summary) -> Result<(), LoopError> {
        let mut rng =
            StdRng::seed_from_u64(self.rig.cfg.seed.wrapping_add(u64::from(self.actor_id)));
        let goals = self.task.goals(&mut self.rig, &self.goal_poses)?;
        if goals.is_empty() {
            return Err(bridge_err(
                &self.rig.links.bridge_addr,
                "the task has no [task] goals",
            ));
        }
        for (i, g) in goals.iter().enumerate() {
            tracing::info!(
                goal = i,
                x = g.x,
                y = g.y,
                yaw = g.yaw,
                "goal state (from the goal image)"
            );
        }
        let mut cycle = GoalCycle::new(goals.len(), self.rig.cfg.episodes_per_goal);
        if let Some(r) = self.recorder.as_mut() {
            r.map(&self.rig.prior_map());
        }
        // Weights loaded from a file do not change; say which they are.
        if let Some(p) = &self.policy
            && p.weights.is_none()
        {
            summary.weights.weights_version = p.version.unwrap_or(0);
        }
        let mut tally = Tally::default();
        while self.episodes.is_none_or(|n| tally.attempts < n) {
            if self
                .rig
                .cfg
                .needs_intervention(self.eval, tally.stuck_in_a_row())
            {
                tally.skipped_in_a_row = 0;
                tally.failed_resets_in_a_row = 0;
                self.intervene(&mut rng, summary);
            }
            if !self.transport.wait(Duration::ZERO) {
                break;
            }
            let mut act_with = None;
            if let (Some(pacer), Some(publisher)) = (self.pacer.as_mut(), self.publisher.as_mut()) {
                match pacer.before_episode(self.transport, publisher, self.redelivery.as_mut()) {
                    Ok(version) => act_with = version,
                    Err(_) => break,
                }
            }
            if let Some(p) = self.policy.as_mut() {
                match act_with {
                    Some(v) if !p.refresh_to(v, self.transport, &mut summary.weights) => break,
                    Some(_) => {}
                    None => p.refresh(&mut summary.weights),
                }
            }
            let goal = goals[cycle.current()];
            if self.eval {
                self.eval_start(cycle.current(), &mut rng)?;
            }
            let end = match self.episode(tally.episode, &goal, &mut rng, summary) {
                Ok(end) => end,
                Err(LoopError::Stopped) => break,
                Err(e) => return Err(e),
            };
            // In practice a trajectory that reaches one of several goals
            // moves on to the next (Algorithm 1's break, after the whole
            // episode); evaluation keeps its episodes per goal, each from
            // its own start. With one goal the task's own reset follows a
            // success (the resetting robot) and the count goes on.
            let reached =
                !self.eval && goals.len() > 1 && matches!(end, End::Done { success: true });
            let switched = cycle.trajectory_done(reached).is_some();
            if !self.count(end, switched, &mut tally, &mut rng, summary)? {
                break;
            }
        }
        if self.eval {
            summary.eval_success_rate = Some(success_rate(tally.successes, tally.attempts));
        }
        Ok(())
    }

    /// Fills in the counters that are kept outside the summary while the
    /// loop runs (also on the way out after a signal or an error).
    pub fn close(&mut self, summary: &mut Summary) {
        if let (Some(r), Some(p)) = (self.redelivery.as_mut(), self.publisher.as_mut()) {
            summary.unconfirmed = r.settle(p, crate::synthetic::SETTLE) as u64;
            summary.resent = r.resent;
        }
        if let Some(p) = &self.publisher {
            let stats = p.stats();
            summary.dropped = stats.dropped;
        }
        summary.stage_s = self.rig.links.times;
        summary.walks = self.rig.links.walks;
        if let Some(r) = self.recorder.as_mut() {
            r.flush();
        }
        if let Some(p) = &self.pacer {
            summary.learner_waits = p.waits;
            summary.stage_s.learner_wait = p.waited_s;
        }
    }

    /// Counts an episode's end and does what follows it (a reset, a
    /// pause); `Ok(false)` when a signal arrived meanwhile.
    fn count(
        &mut self,
        end: End,
        switched: bool,
        tally: &mut Tally,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<bool, LoopError> {
        tally.attempts += 1;
        if end != End::Skipped {
            tally.skipped_in_a_row = 0;
        }
        let reset = self.task.reset_robot_puts_back();
        match end {
            End::Done { success } => {
                tally.episode += 1;
                summary.episodes = tally.episode;
                if success {
                    tally.successes += 1;
                    summary.successes = tally.successes;
                }
                if reset && success {
                    let done = self.request_reset(rng, summary)?;
                    tally.reset_answered(done);
                }
            }
            End::NoReward => summary.truncated_no_reward += 1,
            End::Skipped => {
                summary.skipped += 1;
                tally.skipped_in_a_row += 1;
                // Give the world (and whoever looks at the log) a moment.
                match self.rig.links.pause(self.transport, 1.0) {
                    Ok(()) => {}
                    Err(LoopError::Stopped) => return Ok(false),
                    Err(e) => return Err(e),
                }
            }
        }
        if switched || end == End::Skipped {
            summary.goal_switches += 1;
            // With one target, the goal cycle is the other robot putting
            // the object somewhere new (unless that was just done after a
            // success).
            let reset_done = reset && matches!(end, End::Done { success: true });
            if reset && !reset_done {
                let done = self.request_reset(rng, summary)?;
                tally.reset_answered(done);
            }
        }
        if end == End::Skipped && self.task.holds_object() {
            let _ = self.rig.let_go();
        }
        Ok(true)
    }

    /// The object has not been found or grasped in `stuck_after` episodes
    /// (it lies where no grasp reaches it, or where no camera sees it): the
    /// playpen puts the scene back, as a person would for a real robot;
    /// counted in the summary. Without a world service (real robots) it is
    /// logged and practice goes on.
    fn intervene(&mut self, rng: &mut StdRng, summary: &mut Summary) {
        match self.rig.links.reset_scene(rng.random()) {
            Ok(()) => {
                summary.interventions += 1;
                tracing::warn!(
                    after = self.rig.cfg.stuck_after,
                    interventions = summary.interventions,
                    "the {} could not be found or grasped in {} episodes in a row: the playpen \
                     puts the scene back (counted as an intervention)",
                    self.task.object(),
                    self.rig.cfg.stuck_after
                );
            }
            Err(e) => tracing::warn!(
                "the {} could not be found or grasped in {} episodes in a row and the playpen \
                 cannot put the scene back ({e}); it needs a person",
                self.task.object(),
                self.rig.cfg.stuck_after
            ),
        }
    }

    /// Auto-nav and auto-grasp: `Ok(Some(state))` once in position (and
    /// holding the object where the task needs it).
    pub(super) fn prepare(
        &mut self,
        goal: &rpb::ObjectState,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<Option<rpb::ObjectState>, LoopError> {
        // Grip points that failed this episode: tried last from now on.
        let mut failed: Vec<[f64; 3]> = Vec::new();
        for attempt in 1..=self.rig.cfg.grasp_attempts {
            let (object, body) = match self.look(goal, attempt)? {
                Sighting::Away => return Ok(None),
                Sighting::Again => continue,
                Sighting::Seen(object, body) => (object, body),
            };
            let Some(PreGrasp {
                stand,
                grip,
                turned,
                map,
            }) = self.pre_grasp_pose(&object, goal, body, &failed)?
            else {
                tracing::warn!(
                    attempt,
                    "no free pose to approach the {} from",
                    self.task.object()
                );
                summary.grasp_failures += 1;
                continue;
            };
            if !self.rig.go_to(&map, stand, rng)? {
                tracing::warn!(
                    attempt,
                    "could not reach the pre-grasp pose {stand:?}: {}",
                    self.rig.links.last_walk
                );
                failed.push(grip);
                summary.grasp_failures += 1;
                continue;
            }
            match self.task.take_hold(&mut self.rig, grip, turned)? {
                Hold::Ready => return Ok(Some(object)),
                Hold::Failed(reason) => {
                    failed.push(grip);
                    summary.grasp_failures += 1;
                    tracing::warn!(attempt, "grasp failed: {reason}");
                    self.rig
                        .links
                        .pause(self.transport, 0.2 * f64::from(attempt))?;
                }
            }
        }
        Ok(None)
    }

    /// One look for the object, and where the robot stands.
    fn look(&mut self, goal: &rpb::ObjectState, attempt: u32) -> Result<Sighting, LoopError> {
        let reward = self.task.reward_name();
        let Some(seen) =
            self.rig
                .links
                .evaluate(self.transport, reward, Some(*goal), None, false)?
        else {
            return Ok(Sighting::Away);
        };
        let Some(object) = seen.state else {
            tracing::warn!(
                attempt,
                "the {} is not in view; turning to look",
                self.task.object()
            );
            let obs = self.rig.links.observe()?;
            self.rig.links.command(&Command {
                base_dyaw_rad: 0.5,
                hand: hand_of(&obs),
                ..Command::default()
            })?;
            return Ok(Sighting::Again);
        };
        let obs = self.rig.links.observe()?;
        tracing::debug!(
            attempt,
            x = object.x,
            y = object.y,
            yaw = object.yaw,
            height = object.part_height_m,
            "estimated the {}",
            self.task.object()
        );
        if self.task.tidy(&mut self.rig, &object)? {
            return Ok(Sighting::Again);
        }
        Ok(Sighting::Seen(object, body_of(&obs)))
    }

    /// Where to approach the object from (see [`PreGrasp`]).
    fn pre_grasp_pose(
        &mut self,
        object: &rpb::ObjectState,
        goal: &rpb::ObjectState,
        body: Pose2,
        failed: &[[f64; 3]],
    ) -> Result<Option<PreGrasp>, LoopError> {
        let mut candidates = self.task.approach(object, goal, body);
        // After a failed grasp, the other candidates first (the dustpan's
        // free end is not known from its axis alone; where the robot
        // stands after a try says nothing about which end it is).
        candidates.sort_by_key(|a| failed.iter().any(|f| near_grip(f, &a.grip)));
        let others = self.other_robots()?;
        let map = self.map_around((object.x, object.y), &others);
        // Near a railing the ideal pose may be blocked: turn the approach
        // (as far as the task allows).
        let max_turn = self.task.approach_turn_deg();
        let free = candidates.iter().find_map(|a| {
            let (stand, target) = (a.stand, a.facing);
            let dist = ((stand.x - target.0).powi(2) + (stand.y - target.1).powi(2)).sqrt();
            free_pose_facing(&map, target, stand.yaw, dist, max_turn)
                .map(|p| (p, a.grip, wrap_angle(p.yaw - stand.yaw)))
        });
        Ok(free.map(|(stand, grip, turned)| PreGrasp {
            stand,
            grip,
            turned,
            map,
        }))
    }

    /// The task's map with the object at `object` and the other robots
    /// (`others`, as [`Self::other_robots`] found them) in it: what the
    /// robot walks over near the object.
    fn map_around(&self, object: (f64, f64), others: &[Pose2]) -> CollisionMap {
        let mut map = with_object(self.rig.prior_map(), object, 0.3);
        for &other in others {
            map = map.with_obstacle(Obstacle {
                obstacle_in_world: Pose2::iso(other),
                shape: Cuboid::new(Vector2::new(0.7, 0.4)),
            });
        }
        map
    }

    fn other_robots(&mut self) -> Result<Vec<Pose2>, LoopError> {
        let mut out = Vec::new();
        for n in self.others.clone() {
            out.push(self.rig.links.other_pose(&n)?);
        }
        Ok(out)
    }

    /// Sends a transition whose frames are in shared memory already;
    /// keeps a copy for the learner's redelivery, which also serves a
    /// send that has to be tried again.
    pub(super) fn send(
        &mut self,
        (header, payload): (TransitionHeader, Option<LoanedPayload>),
        summary: &mut Summary,
    ) -> Result<(), LoopError> {
        let (Some(publisher), Some(loaned)) = (self.publisher.as_mut(), payload) else {
            return Ok(());
        };
        if let Some(r) = self.redelivery.as_mut() {
            r.sync(publisher).map_err(LoopError::Transport)?;
        }
        if let Some(pacer) = self.pacer.as_mut()
            && pacer
                .before_send(self.transport, publisher, self.redelivery.as_mut())
                .is_err()
        {
            return Err(LoopError::Stopped);
        }
        let copy = loaned.bytes().map(<[u8]>::to_vec).unwrap_or_default();
        let started = Instant::now();
        let mut sent = publisher.send_loaned(&header, loaned);
        // The loaned sample reached a learner that had not attached yet:
        // the copy goes out with the same number, once it has.
        if matches!(sent, Err(TransitionSendError::NotAttached { .. })) {
            sent = publisher.send(&header, &[&copy]);
        }
        self.rig.links.times.transport += started.elapsed().as_secs_f64();
        loop {
            match sent {
                Ok(seq) => {
                    summary.sent += 1;
                    if let Some(r) = self.redelivery.as_mut() {
                        r.keep(&header, seq, vec![copy]);
                    }
                    return Ok(());
                }
                Err(TransitionSendError::Interrupted { .. }) => return Err(LoopError::Stopped),
                Err(TransitionSendError::Invalid(e)) => {
                    return Err(LoopError::Transport(TransitionSendError::Invalid(e)));
                }
                Err(e) => {
                    tracing::warn!("{e}; retrying");
                    if !self.transport.wait(Duration::from_millis(100)) {
                        return Err(LoopError::Stopped);
                    }
                    // A learner that restarted gets what it lost first.
                    if let Some(r) = self.redelivery.as_mut() {
                        r.sync(publisher).map_err(LoopError::Transport)?;
                    }
                    let started = Instant::now();
                    sent = publisher.send(&header, &[&copy]);
                    self.rig.links.times.transport += started.elapsed().as_secs_f64();
                }
            }
        }
    }

    /// The episode cannot be completed: the transition before the failed
    /// step goes out marked truncated; the failed step is not sent.
    pub(super) fn truncate(
        &mut self,
        pending: Option<(TransitionHeader, Option<LoanedPayload>)>,
        summary: &mut Summary,
    ) -> Result<End, LoopError> {
        if let Some(mut p) = pending {
            p.0.flags = p.0.flags | TransitionFlags::TRUNCATED;
            self.send(p, summary)?;
        }
        if self.task.holds_object() {
            let _ = self.rig.let_go();
        }
        Ok(End::NoReward)
    }

    pub(super) fn policy_action(
        &self,
        obs: &[f32],
        frames: Option<&FrameStacker>,
        rng: &mut StdRng,
    ) -> (Vec<f32>, Option<u64>) {
        match &self.policy {
            Some(p) if p.version.is_some() => {
                let batch = ObsBatch {
                    vectors: tch::Tensor::from_slice(obs).view([1, obs.len() as i64]),
                    images: frames.map(FrameStacker::images).unwrap_or_default(),
                };
                (p.act(&batch, self.eval, self.action_dim), p.version)
            }
            _ => (
                (0..self.action_dim)
                    .map(|_| rng.random_range(-1.0..=1.0f32))
                    .collect(),
                None,
            ),
        }
    }

    /// Asks the resetting robot to put the object back, after backing off
    /// out of its way; `Ok(false)` when the request failed or went
    /// unanswered (counted; practice goes on, and `stuck_after` of them in
    /// a row call for an intervention).
    fn request_reset(
        &mut self,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<bool, LoopError> {
        if self.cycle.is_none() {
            return Ok(true);
        }
        // Out of the way: back off with the broom raised clear.
        for _ in 0..2 {
            self.rig.links.command(&Command {
                base_dx_m: -self.rig.scale.step_m,
                hand: HandPose {
                    x: HandPose::default().x,
                    z: 0.3,
                    ..HandPose::default()
                },
                ..Command::default()
            })?;
        }
        // Then out of the way: the resetting robot stands where the
        // sweeper pushed from (beside a railing or in a corner there is no
        // other pose to pick the bag up from), and walks there from its
        // home.
        let others = self.other_robots()?;
        if let (Some(o), Some(fetcher)) = (self.last_object, others.first()) {
            let map = self.map_around((o.x, o.y), &others);
            let body = body_of(&self.rig.links.observe()?);
            let wait = wait_pose(&map, (o.x, o.y), *fetcher, body, CLEAR_OF_RESET_M, ASIDE_M);
            if let Some(stand) = wait
                && !self.rig.go_to(&map, stand, rng)?
            {
                tracing::warn!("could not walk out of the resetting robot's way");
            }
        }
        let Some(channel) = self.cycle.as_mut() else {
            return Ok(true);
        };
        // Each request has its own cycle number; the reply repeats it.
        let waiting = format!(
            "{} in the target: waiting for the resetting robot",
            self.task.object()
        );
        let request = ResetRequest {
            cycle: summary.resets,
            object: self.last_object.map(|o| (o.x as f32, o.y as f32)),
            timeout: Duration::from_secs(240),
            poll: Duration::from_millis(1),
            waiting: &waiting,
        };
        summary.resets += 1;
        match request_reset(self.transport, channel, &request) {
            ResetAnswer::Done => Ok(true),
            ResetAnswer::Failed | ResetAnswer::TimedOut | ResetAnswer::NotSent => {
                summary.reset_failures += 1;
                Ok(false)
            }
            ResetAnswer::Stopped => Err(LoopError::Stopped),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_resets_in_a_row_count_as_stuck_until_one_succeeds() {
        let mut t = Tally::default();
        t.reset_answered(false);
        t.reset_answered(false);
        // A practised episode between them does not clear them: the bag
        // is still where no one can pick it up.
        t.skipped_in_a_row = 0;
        t.reset_answered(false);
        assert_eq!(t.stuck_in_a_row(), 3);
        t.reset_answered(true);
        assert_eq!(t.stuck_in_a_row(), 0);
        t.skipped_in_a_row = 2;
        assert_eq!(t.stuck_in_a_row(), 2);
    }
}
