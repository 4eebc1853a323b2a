//! The end-to-end suite, one test binary: real `biped` processes on
//! loopback (free ports, multicast scouting off), with faults. `util` holds
//! the per-test cluster over the shared supervisor (`cluster`).

mod cluster;
mod flood;
mod shm;
mod trust;
mod util;
