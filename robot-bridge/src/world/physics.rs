//! The rapier2d side of the world: the body and collider sets, one
//! deterministic physics step, and the collision groups that keep the
//! broom head from pushing robots while it still sweeps the bag and chair.

use rapier2d::prelude::{
    CCDSolver, ColliderSet, DefaultBroadPhase, Group, ImpulseJointSet, IntegrationParameters,
    InteractionGroups, InteractionTestMode, IslandManager, MultibodyJointSet, NarrowPhase,
    PhysicsPipeline, RigidBodyHandle, RigidBodySet,
};

use super::Pose2;

pub(super) struct Physics {
    pipeline: PhysicsPipeline,
    params: IntegrationParameters,
    islands: IslandManager,
    broad: DefaultBroadPhase,
    narrow: NarrowPhase,
    pub(super) bodies: RigidBodySet,
    pub(super) colliders: ColliderSet,
    joints: ImpulseJointSet,
    multibody: MultibodyJointSet,
    ccd: CCDSolver,
}

impl std::fmt::Debug for Physics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Physics")
            .field("bodies", &self.bodies.len())
            .field("colliders", &self.colliders.len())
            .finish()
    }
}

impl Physics {
    pub(super) fn new(dt: f64) -> Self {
        let params = IntegrationParameters {
            dt: dt as f32,
            ..IntegrationParameters::default()
        };
        Self {
            pipeline: PhysicsPipeline::new(),
            params,
            islands: IslandManager::new(),
            broad: DefaultBroadPhase::new(),
            narrow: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            joints: ImpulseJointSet::new(),
            multibody: MultibodyJointSet::new(),
            ccd: CCDSolver::new(),
        }
    }

    pub(super) fn step(&mut self) {
        self.pipeline.step(
            &nalgebra::Vector2::zeros(),
            &self.params,
            &mut self.islands,
            &mut self.broad,
            &mut self.narrow,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.joints,
            &mut self.multibody,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    pub(super) fn pose(&self, h: RigidBodyHandle) -> Pose2 {
        Pose2::from_iso(self.bodies[h].position())
    }
}

pub(super) const GROUP_ROBOT: Group = Group::GROUP_1;
pub(super) const GROUP_CHAIR: Group = Group::GROUP_2;
pub(super) const GROUP_BROOM: Group = Group::GROUP_3;
pub(super) const GROUP_BAG: Group = Group::GROUP_4;
pub(super) const GROUP_STATIC: Group = Group::GROUP_5;

pub(super) fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}
