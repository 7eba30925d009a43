//! The generated messages and services, one module per protocol. The
//! messages every protocol shares (`proto/common.proto`: poses,
//! intrinsics, RGB-D images) are re-exported into `robot` and `reward`,
//! so `pb::robot::RgbdImage` and `pb::reward::RgbdImage` are one type.

#[allow(missing_docs, clippy::all, missing_debug_implementations)]
mod generated {
    // The nesting mirrors the proto packages: prost refers to another
    // package's messages by relative paths (`super::super::common::v1`).
    pub mod autopractice {
        pub mod common {
            pub mod v1 {
                tonic::include_proto!("autopractice.common.v1");
            }
        }
        pub mod robot {
            pub mod v1 {
                tonic::include_proto!("autopractice.robot.v1");
            }
        }
        pub mod reward {
            pub mod v1 {
                tonic::include_proto!("autopractice.reward.v1");
            }
        }
        pub mod bench {
            tonic::include_proto!("autopractice.bench");
        }
    }
}

/// `proto/common.proto`: poses, intrinsics, RGB-D images.
pub mod common {
    pub use super::generated::autopractice::common::v1::*;
}

/// `proto/robot.proto`: `RobotService`, `CameraService`, `WorldService`.
pub mod robot {
    pub use super::common::*;
    pub use super::generated::autopractice::robot::v1::*;
}

/// `proto/reward.proto`: `RewardService`.
pub mod reward {
    pub use super::common::*;
    pub use super::generated::autopractice::reward::v1::*;
}

/// `proto/transport_bench.proto`: the transport benchmark's gRPC baseline.
pub mod bench {
    pub use super::generated::autopractice::bench::*;
}
