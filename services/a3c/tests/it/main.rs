//! The A3C core's integration tests, one binary: the in-process driver is
//! reproducible, honours the `[train]` keys, and learns to walk.

mod local;
