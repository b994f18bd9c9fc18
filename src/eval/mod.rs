//! Metrics against the truth, and pictures for people (with words: [`lettering`]).

pub mod lettering;
pub mod metrics;
pub mod pictures;
