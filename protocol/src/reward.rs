//! The reward server's client, with the reward protocol's message-size
//! limits. The channel is the caller's ([`crate::channel::endpoint`]):
//! actors connect lazily and handle an outage per call, the remote
//! segmentation backend adds TLS.

use tonic::transport::Channel;

use crate::auth::{Authed, Bearer};
use crate::channel::REWARD_MAX_MESSAGE_BYTES;
use crate::pb::reward::reward_service_client::RewardServiceClient;

/// A `RewardService` client.
pub type RewardClient = RewardServiceClient<Authed>;

/// A client over `channel` that sends and accepts the reward protocol's
/// largest messages, with `token` on every call.
pub fn client(channel: Channel, token: &Bearer) -> RewardClient {
    RewardServiceClient::new(token.on(channel))
        .max_decoding_message_size(REWARD_MAX_MESSAGE_BYTES)
        .max_encoding_message_size(REWARD_MAX_MESSAGE_BYTES)
}
