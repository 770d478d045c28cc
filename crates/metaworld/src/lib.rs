//! placeholder

pub mod policies;
