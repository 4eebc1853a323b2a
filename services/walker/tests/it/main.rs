//! The walker's integration tests, one binary (ripgrep's layout): the
//! spring model against the paper's equations and the servo model against
//! DESIGN.md §1b.

mod servo;
mod spring;
