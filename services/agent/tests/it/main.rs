//! The agent's integration tests, one binary: files and checkpoints,
//! gradients against finite differences, and learning to walk.

mod files;
mod gradients;
