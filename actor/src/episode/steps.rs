//! One episode of the learning loop: its start (controllers, prior, safety
//! layer, first frames), each step (act, score, record its transition) and
//! its end. A transition is held back one step, so that the one before a
//! step without reward can go out marked truncated.

use learner::frames::{FrameGeometry, FrameStacker};
use nalgebra::Vector2;
use protocol::pb::reward as rpb;
use protocol::{Command, Gripper, Pose2};
use rand::rngs::StdRng;
use shm_schemas::{
    Controller, LoanedPayload, TransitionFlags, TransitionHeader, TransitionSendError,
};

use super::action::command_of;
use super::learn::{End, LearnLoop};
use super::links::{FrameParts, LoopError, Seen, bridge_err};
use super::observation::{body_of, hand_of, observation};
use super::record::{EndReason, EpisodeRecord, TdEnd, controller_name};
use super::summary::Summary;
use super::task::{Prior, StepView};
use crate::config::{Combine, EpisodeControl, RunMode};
use crate::control::{PolicyMode, compose, learned_action, prior_stalled};
use crate::recording::StepFrame;
use crate::safety::{BaseCommand, SafetyLayer};
use crate::video::EpisodeVideo;

/// An episode under way.
struct Ongoing {
    episode: u64,
    object: rpb::ObjectState,
    grip_z: f64,
    /// How the policy takes part (none: the prior alone); a sequential
    /// prior's turn is cut short where it stalls.
    mode: Option<PolicyMode>,
    prior_data: bool,
    prior: Box<dyn Prior>,
    safety: SafetyLayer,
    obs_now: Vec<f32>,
    frames: Option<Frames>,
    /// The last transition, not sent yet: its frames are in shared
    /// memory already (none without a learner).
    pending: Option<(TransitionHeader, Option<LoanedPayload>)>,
    success: bool,
    /// The episode's record; its rewards are the episode's.
    record: EpisodeRecord,
    /// The episode goes into the run's recording.
    recorded: bool,
    /// Its evaluation video (none: no video).
    video: Option<EpisodeVideo>,
}

/// The pixel profile's frames of an episode.
struct Frames {
    geometry: FrameGeometry,
    stacker: FrameStacker,
    /// The first frame set and the goal frames, for the first transition.
    first: FrameParts,
}

/// What a step's action was made of.
struct Acted {
    command: Command,
    /// The episode's last step: the horizon's, or one that opens the hand.
    last: bool,
    action: Vec<f32>,
    prior_action: Vec<f32>,
    policy_action: Vec<f32>,
    controller: Controller,
    version: Option<u64>,
    /// The safety layer clipped the base command.
    clipped: bool,
    /// Where the body stood when the action was chosen.
    body: Pose2,
}

/// What the reward server made of a step.
struct Scored {
    state: rpb::ObjectState,
    reward: f64,
    success: bool,
}

/// How a step left the episode.
enum After {
    Next,
    Ended,
    Cut,
}

impl LearnLoop<'_> {
    pub(super) fn episode(
        &mut self,
        episode: u64,
        goal: &rpb::ObjectState,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<End, LoopError> {
        let failures_before = summary.grasp_failures;
        let mut record = EpisodeRecord {
            episode,
            goal: [goal.x, goal.y, goal.yaw],
            ..EpisodeRecord::default()
        };
        let Some(object) = self.prepare(goal, rng, summary)? else {
            tracing::warn!(
                "episode {episode}: could not find or grasp the {} after {} attempts; next goal",
                self.task.object(),
                self.rig.cfg.grasp_attempts
            );
            record.grasp_failures = summary.grasp_failures - failures_before;
            // Where the object lay that no grasp reached (the playpen only).
            record.lost_truth = self.rig.links.truth(self.task.object())?;
            self.write_record(record, EndReason::Skipped, TdEnd::None, false);
            return Ok(End::Skipped);
        };
        record.grasp_failures = summary.grasp_failures - failures_before;
        let mut run = self.start(episode, object, goal, rng, record)?;
        for step in 0..self.horizon {
            let after = match self.step(&mut run, goal, step, rng, summary) {
                // The run stops mid-episode: its record keeps the steps taken.
                Err(LoopError::Stopped) => {
                    self.write_record(run.record, EndReason::Stopped, TdEnd::None, false);
                    return Err(LoopError::Stopped);
                }
                other => other?,
            };
            match after {
                After::Next => {}
                After::Ended => break,
                After::Cut => {
                    let sent = run.pending.is_some();
                    let end = self.truncate(run.pending.take(), summary)?;
                    let td = if sent { TdEnd::Bootstrap } else { TdEnd::None };
                    self.end_views(&mut run, EndReason::LostDetection, false);
                    self.write_record(run.record, EndReason::LostDetection, td, false);
                    return Ok(end);
                }
            }
        }
        self.finish(run, summary)
    }

    /// Writes an episode's record with how it ended.
    fn write_record(&mut self, mut record: EpisodeRecord, end: EndReason, td: TdEnd, ok: bool) {
        record.end = Some(end);
        record.td_end = Some(td);
        record.success = ok;
        if let Some(log) = self.records.as_mut() {
            log.write(&record);
        }
    }

    fn start(
        &mut self,
        episode: u64,
        object: rpb::ObjectState,
        goal: &rpb::ObjectState,
        rng: &mut StdRng,
        mut record: EpisodeRecord,
    ) -> Result<Ongoing, LoopError> {
        let obs0 = self.rig.links.observe()?;
        let body0 = body_of(&obs0);
        record.start = Some([object.x, object.y, object.yaw]);
        record.robot_start = Some([body0.x, body0.y, body0.yaw]);
        let grip_z = hand_of(&obs0).z;
        // Which controller acts this episode. A fresh actor without weights
        // runs the prior alone in `ours` sequential and separate (the policy
        // would be random); `only-rl` and a residual agent act randomly
        // until weights come.
        let no_weights = self.policy.as_ref().is_none_or(|p| p.version.is_none());
        let EpisodeControl {
            policy: mode,
            prior_data,
        } = self.rig.cfg.episode_control(episode, self.eval, no_weights);
        let prior = self.task.prior(&self.rig, goal, body_of(&obs0), rng);
        let safety = SafetyLayer::new(self.rig.prior_map());
        let obs_now = observation(
            body_of(&obs0),
            hand_of(&obs0),
            &object,
            goal,
            (0, self.horizon),
            self.sees_object,
        );
        let frames = self.first_frames(goal)?;
        let recorded = self.recorder.as_ref().is_some_and(|r| r.records(episode));
        let video = self.videos.is_some().then(EpisodeVideo::new);
        self.rig.links.keep = recorded || video.is_some();
        Ok(Ongoing {
            episode,
            object,
            grip_z,
            mode,
            prior_data,
            prior,
            safety,
            obs_now,
            frames,
            pending: None,
            success: false,
            record,
            recorded,
            video,
        })
    }

    /// The pixel profile: the episode's first frame set and goal frames.
    fn first_frames(&mut self, goal: &rpb::ObjectState) -> Result<Option<Frames>, LoopError> {
        let Some(px) = &self.pixels else {
            return Ok(None);
        };
        let geometry = FrameGeometry::new(&px.layout);
        let initial = self.rig.links.frame_set(&geometry)?;
        let goal_frames = self.rig.links.goal_frames(
            &geometry,
            self.task.object(),
            Pose2::new(goal.x, goal.y, goal.yaw),
        )?;
        let mut stacker = FrameStacker::new(&px.layout, px.frame_stack);
        stacker
            .start_parts(&initial, &goal_frames)
            .map_err(|e| bridge_err(&self.rig.links.bridge_addr, e))?;
        let mut first = initial;
        first.extend(goal_frames);
        Ok(Some(Frames {
            geometry,
            stacker,
            first,
        }))
    }

    fn step(
        &mut self,
        run: &mut Ongoing,
        goal: &rpb::ObjectState,
        step: u32,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<After, LoopError> {
        let acted = self.act(run, step, rng, summary)?;
        let Some(scored) = self.score(run, goal, step, &acted)? else {
            return Ok(After::Cut);
        };
        let s = &scored.state;
        run.record.step(
            controller_name(acted.controller),
            &acted.action,
            &acted.policy_action,
            [s.x, s.y, s.yaw],
            scored.reward,
        );
        run.record.policy_version = acted.version.unwrap_or(0);
        self.record(run, goal, step, &acted, &scored, summary)
    }

    /// The step's action (prior, policy, or both composed) and its command,
    /// checked by the safety layer.
    fn act(
        &mut self,
        run: &mut Ongoing,
        step: u32,
        rng: &mut StdRng,
        summary: &mut Summary,
    ) -> Result<Acted, LoopError> {
        let robot = self.rig.links.observe()?;
        let body = body_of(&robot);
        let hand = hand_of(&robot);
        let now = StepView {
            step,
            horizon: self.horizon,
            body,
            hand,
            object: run.object,
        };
        let prior_action = run.prior.act(&now, rng);
        let stacker = run.frames.as_ref().map(|f| &f.stacker);
        let started = std::time::Instant::now();
        let (policy_action, version) = self.policy_action(&run.obs_now, stacker, rng);
        self.rig.links.times.policy += started.elapsed().as_secs_f64();
        let (action, controller) = match run.mode {
            None => (prior_action.clone(), Controller::Prior),
            Some(m) => compose(m, step, &prior_action, &policy_action),
        };
        let scale = self.rig.scale;
        let mut command = command_of(self.task.action_space(), &action, hand, run.grip_z, scale);
        let checked = run.safety.check(
            &Pose2::iso(body),
            BaseCommand {
                delta_m: Vector2::new(command.base_dx_m as f32, command.base_dy_m as f32),
                delta_yaw_rad: command.base_dyaw_rad as f32,
            },
        );
        let clipped = checked.clipped();
        if clipped {
            summary.safety_clips += 1;
        }
        // Back from the layer's f32, within the per-step limits.
        let (lin, ang) = (scale.step_m, scale.turn_rad);
        command.base_dx_m = f64::from(checked.command.delta_m.x).clamp(-lin, lin);
        command.base_dy_m = f64::from(checked.command.delta_m.y).clamp(-lin, lin);
        command.base_dyaw_rad = f64::from(checked.command.delta_yaw_rad).clamp(-ang, ang);
        let released = command.gripper == Gripper::Open;
        let cfg = &self.rig.cfg;
        let residual_agent = cfg.mode == RunMode::Ours && cfg.combine == Combine::Residual;
        let action = learned_action(residual_agent, controller, &action, &policy_action);
        Ok(Acted {
            command,
            last: released || step + 1 == self.horizon,
            action,
            prior_action,
            policy_action,
            controller,
            version,
            clipped,
            body,
        })
    }

    /// Sends the command and asks the reward server; `None` when no reward
    /// can be had for the step.
    fn score(
        &mut self,
        run: &mut Ongoing,
        goal: &rpb::ObjectState,
        step: u32,
        acted: &Acted,
    ) -> Result<Option<Scored>, LoopError> {
        let (mut command, last) = (acted.command, acted.last);
        self.task.finish_command(&mut command, last);
        let reply = self.rig.links.command(&command)?;
        // What happened to the robot during the step (a grasp that
        // slipped, an object let go) goes to the log.
        for event in &reply.events {
            tracing::info!(step, "{event}");
        }
        self.task.after_command(&mut self.rig, last)?;
        let seen = self.rig.links.evaluate(
            self.transport,
            self.task.reward_name(),
            Some(*goal),
            Some(run.object),
            last && self.task.judges_last_step(),
        )?;
        let Some(seen) = seen else {
            return Ok(None);
        };
        self.keep_step(run, goal, step, acted, &seen)?;
        let (Some(state), Some(reward)) = (seen.state, seen.reward) else {
            let why = if seen.rejected.is_empty() {
                "nothing was detected".to_owned()
            } else {
                format!("refused: {}", seen.rejected.join("; "))
            };
            tracing::warn!(
                "episode {} step {step}: the {} is not detected ({why}); no reward to give",
                run.episode,
                self.task.object()
            );
            run.record.lost_because = seen.rejected;
            run.record.lost_truth = self.rig.links.truth(self.task.object())?;
            return Ok(None);
        };
        tracing::debug!(
            step,
            x = state.x,
            y = state.y,
            yaw = state.yaw,
            reward,
            success = seen.success,
            "step scored"
        );
        Ok(Some(Scored {
            state,
            reward,
            success: seen.success,
        }))
    }

    /// Takes in the scored step and queues its transition (sending the one
    /// before it).
    fn record(
        &mut self,
        run: &mut Ongoing,
        goal: &rpb::ObjectState,
        step: u32,
        acted: &Acted,
        scored: &Scored,
        summary: &mut Summary,
    ) -> Result<After, LoopError> {
        let stall_m = self.rig.cfg.prior_stall_m;
        // The prior's steps in a sequential mode only: after a stall the
        // policy acts, so it is cut short once.
        if let Some(mode) = run.mode
            && acted.controller == Controller::Prior
            && prior_stalled(
                &acted.prior_action,
                [run.object.x, run.object.y],
                [scored.state.x, scored.state.y],
                stall_m,
            )
        {
            run.mode = Some(mode.after_stall(step));
            summary.prior_stalls += 1;
            tracing::info!(
                episode = run.episode,
                step,
                "the prior stalled (the {} stayed within {stall_m} m); the policy takes over",
                self.task.object()
            );
        }
        run.object = scored.state;
        self.last_object = Some(scored.state);
        let after = self.rig.links.observe()?;
        let next = observation(
            body_of(&after),
            hand_of(&after),
            &run.object,
            goal,
            (step + 1, self.horizon),
            self.sees_object,
        );
        let stop_early = self
            .task
            .stops_early(&self.rig.cfg, acted.last, scored.success);
        run.success |= scored.success;
        let end_now = stop_early || step + 1 == self.horizon;
        let (flags, payload) = self.flags_and_frames(run, step, end_now)?;
        let mut header = TransitionHeader {
            episode: run.episode,
            step,
            policy_version: acted.version.unwrap_or(0),
            controller: acted.controller as u8,
            flags,
            reward: scored.reward as f32,
            ..TransitionHeader::default()
        };
        let prior_padded = padded(&acted.prior_action, self.action_dim);
        let action_padded = padded(&acted.action, self.action_dim);
        header
            .set_vectors(&run.obs_now, &next, &action_padded, &prior_padded)
            .map_err(|e| LoopError::Transport(TransitionSendError::Invalid(e)))?;
        if let Some(p) = run.pending.take() {
            self.send(p, summary)?;
        }
        run.pending = Some((header, payload));
        run.obs_now = next;
        Ok(if end_now { After::Ended } else { After::Next })
    }

    /// The transition's flags, and its frames: the new observation's (after
    /// the first ones and the goal in an episode's first transition),
    /// written as they arrive into the shared-memory sample they go out
    /// in (none without a learner to send to).
    fn flags_and_frames(
        &mut self,
        run: &mut Ongoing,
        step: u32,
        end_now: bool,
    ) -> Result<(TransitionFlags, Option<LoanedPayload>), LoopError> {
        let mut flags = TransitionFlags::empty();
        if step == 0 {
            flags = flags | TransitionFlags::FIRST;
        }
        if let Some(f) = run.frames.as_ref()
            && step == 0
        {
            // Replay starts an episode's frames on this flag, even when
            // the layout has goal sources only.
            flags = flags | TransitionFlags::INITIAL_FRAMES;
            if !f.geometry.goal.is_empty() {
                flags = flags | TransitionFlags::GOAL_FRAMES;
            }
        }
        if run.prior_data {
            flags = flags | TransitionFlags::PRIOR_DATA;
        }
        if end_now {
            // An episode that ends here ends the task, and its last
            // transition is terminal (no bootstrap):
            // - at the horizon: the observation carries the step (t / H),
            //   so nothing follows, and a target bootstrapped from a time
            //   (H / H) the critic never sees as an input is extrapolation;
            // - at an early stop (success, or the dustpan's release):
            //   bootstrapping from the goal told the critic that the goal's
            //   reward goes on for ever (chair: its estimate at the first
            //   step ran 26 above the returns that followed).
            // Only an episode cut short (no reward to be had: `truncate`)
            // bootstraps.
            flags = flags | TransitionFlags::TERMINAL;
            if run.success {
                flags = flags | TransitionFlags::SUCCESS;
            }
        }
        let mut payload = match self.publisher.as_ref() {
            Some(p) => Some(p.loan(flags).map_err(LoopError::Transport)?),
            None => None,
        };
        if let Some(f) = run.frames.as_mut() {
            let next_frames = self.rig.links.frame_set(&f.geometry)?;
            f.stacker
                .push_parts(&next_frames)
                .map_err(|e| bridge_err(&self.rig.links.bridge_addr, e))?;
            if let Some(loan) = payload.as_mut() {
                let first = if step == 0 {
                    std::mem::take(&mut f.first)
                } else {
                    Vec::new()
                };
                for frame in first.iter().chain(&next_frames) {
                    loan.push(frame)
                        .map_err(|e| bridge_err(&self.rig.links.bridge_addr, e))?;
                }
            }
        }
        Ok((flags, payload))
    }

    fn finish(&mut self, mut run: Ongoing, summary: &mut Summary) -> Result<End, LoopError> {
        if let Some(p) = run.pending.take() {
            self.send(p, summary)?;
        }
        self.task.after_episode(&mut self.rig)?;
        let ok = self.task.episode_success(&run.record.rewards, run.success);
        let end = if ok {
            EndReason::Success
        } else if run.record.rewards.len() < self.horizon as usize {
            EndReason::EarlyStop
        } else {
            EndReason::TimeLimit
        };
        self.end_views(&mut run, end, ok);
        tracing::info!(
            episode = run.episode,
            steps = run.record.rewards.len(),
            return_ = run.record.rewards.iter().sum::<f64>(),
            success = ok,
            "episode done"
        );
        // Every episode that reaches its end is terminal for the learner.
        let td = if self.publisher.is_some() {
            TdEnd::Terminal
        } else {
            TdEnd::None
        };
        self.write_record(run.record, end, td, ok);
        Ok(End::Done { success: ok })
    }
}

impl LearnLoop<'_> {
    /// A step for the recording and the video: what the reward server was
    /// given and said, the action and who chose it, the poses.
    fn keep_step(
        &mut self,
        run: &mut Ongoing,
        goal: &rpb::ObjectState,
        step: u32,
        acted: &Acted,
        seen: &Seen,
    ) -> Result<(), LoopError> {
        let looked = seen.kept.as_ref();
        let goal = [goal.x, goal.y, goal.yaw];
        if let (Some(video), Some(frame)) =
            (run.video.as_mut(), looked.and_then(|l| l.frames.first()))
        {
            let shown = seen.state.unwrap_or(run.object);
            video.push(
                frame,
                goal,
                [shown.x, shown.y, shown.yaw],
                seen.state.is_some(),
            );
        }
        if !run.recorded {
            if let Some(r) = self.recorder.as_mut() {
                r.skip();
            }
            return Ok(());
        }
        let truth = self.rig.links.truth(self.task.object())?;
        let robot = self.rig.links.robot.name().to_owned();
        let b = acted.body;
        if let Some(r) = self.recorder.as_mut() {
            r.step(&StepFrame {
                episode: run.episode,
                step,
                looked,
                goal,
                truth: truth.as_ref(),
                robot: (&robot, [b.x, b.y, b.yaw]),
                action: &acted.action,
                prior: &acted.prior_action,
                policy: &acted.policy_action,
                controller: controller_name(acted.controller),
                clipped: acted.clipped,
            });
        }
        Ok(())
    }

    /// The episode's end in the recording, and its video written.
    fn end_views(&mut self, run: &mut Ongoing, end: EndReason, ok: bool) {
        self.rig.links.keep = false;
        if run.recorded
            && let Some(r) = self.recorder.as_mut()
        {
            r.end(run.episode, &format!("{end:?}"), ok);
        }
        if let (Some(video), Some(dir)) = (run.video.take(), self.videos.as_ref()) {
            let robot = self.rig.links.robot.name().to_owned();
            // An episode cut short keeps its number for the next attempt:
            // that one's video goes beside it.
            let videos = dir.join(runfiles::VIDEOS_DIR);
            let written = std::fs::create_dir_all(&videos)
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    let name = runfiles::eval_video_file(&robot, run.episode);
                    video.write(&runfiles::unused_path(&videos, &name))
                });
            if let Err(e) = written {
                tracing::warn!("evaluation video: {e}");
            }
        }
    }
}

/// `v` cut or padded with zeros to `dim`.
fn padded(v: &[f32], dim: usize) -> Vec<f32> {
    (0..dim).map(|i| v.get(i).copied().unwrap_or(0.0)).collect()
}
