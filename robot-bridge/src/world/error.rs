//! The world's refusals: [`WorldError`], each naming what was wrong, so a
//! client sees which field of its request to fix.

/// A refused request; each names what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// No robot of that name.
    #[error("unknown robot {}; this world has: {known}", protocol::quote(.name))]
    UnknownRobot {
        /// The requested name.
        name: String,
        /// Known names.
        known: String,
    },
    /// No object of that name in this scene.
    #[error("unknown object {}; this scene has: {known}", protocol::quote(.name))]
    UnknownObject {
        /// The requested name.
        name: String,
        /// Known names.
        known: String,
    },
    /// A field's value is unusable.
    #[error("{field} = {value}: {reason}")]
    InvalidArgument {
        /// The field.
        field: String,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: String,
    },
}

pub(super) fn invalid_arg(field: &str, value: impl ToString, reason: impl ToString) -> WorldError {
    WorldError::InvalidArgument {
        field: field.to_owned(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}
