//! The walker's integration tests, one binary (ripgrep's layout): the
//! spring model against the paper's equations and the servo model against
//! docs/MODEL.md ("The servo hip").

mod servo;
mod spring;
