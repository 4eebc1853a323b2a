//! Newest-only broadcasting off the learner's thread, free of zenoh.
//!
//! The compute thread [`Latest::offer`]s each new weights message and goes
//! on at once; a broadcaster thread publishes the newest one offered. A
//! message not yet sent when a newer one arrives is superseded (workers
//! only ever want the newest weights). A publish that takes longer than
//! [`STALL`] (a subscriber that stopped reading) is counted as stalled, and
//! the broadcaster then pauses for [`STALL`] so that zenoh can close the
//! stuck transport; it holds up the broadcaster, never the learner.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A publish slower than this counts as stalled.
pub const STALL: Duration = Duration::from_secs(1);

pub use a3c::BroadcastStats;

#[derive(Debug)]
struct Slot<T> {
    next: Option<T>,
    closed: bool,
    stats: BroadcastStats,
}

/// The one-message mailbox between the learner and the broadcaster.
#[derive(Debug)]
pub struct Latest<T> {
    slot: Mutex<Slot<T>>,
    ready: Condvar,
}

impl<T> Default for Latest<T> {
    fn default() -> Self {
        Self {
            slot: Mutex::new(Slot {
                next: None,
                closed: false,
                stats: BroadcastStats::default(),
            }),
            ready: Condvar::new(),
        }
    }
}

impl<T> Latest<T> {
    fn lock(&self) -> MutexGuard<'_, Slot<T>> {
        self.slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Replaces whatever is waiting with `m`; never blocks beyond the lock.
    pub fn offer(&self, m: T) {
        let mut s = self.lock();
        if s.next.replace(m).is_some() {
            s.stats.superseded += 1;
        }
        self.ready.notify_one();
    }

    /// The newest message, waiting for one; `None` once closed and empty.
    fn take(&self) -> Option<T> {
        let mut s = self.lock();
        loop {
            if let Some(m) = s.next.take() {
                return Some(m);
            }
            if s.closed {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(|p| p.into_inner());
        }
    }

    fn count(&self, took: Duration, ok: bool) {
        let mut s = self.lock();
        s.stats.sent += u64::from(ok);
        if !ok || took > STALL {
            s.stats.stalled += 1;
        }
    }

    /// The broadcaster ends after sending what is waiting.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// The counts so far.
    pub fn stats(&self) -> BroadcastStats {
        self.lock().stats
    }
}

/// Starts the broadcaster thread over `publish`. Close the returned
/// [`Latest`] and join the handle to send the last message and stop.
pub fn spawn<T: Send + 'static>(
    name: &str,
    mut publish: impl FnMut(T) -> anyhow::Result<()> + Send + 'static,
) -> std::io::Result<(Arc<Latest<T>>, JoinHandle<()>)> {
    let latest = Arc::new(Latest::default());
    let l2 = latest.clone();
    let mut last_warn: Option<Instant> = None;
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            while let Some(m) = l2.take() {
                let t0 = Instant::now();
                let r = publish(m);
                let took = t0.elapsed();
                if (r.is_err() || took > STALL)
                    && last_warn.is_none_or(|t| t.elapsed() > Duration::from_secs(60))
                {
                    last_warn = Some(Instant::now());
                    match &r {
                        Err(e) => tracing::warn!("cannot publish the weights: {e:#}"),
                        Ok(()) => tracing::warn!(
                            "publishing the weights took {:.1} s: a subscriber is not reading; the learner goes on (logged at most once a minute)",
                            took.as_secs_f64()
                        ),
                    }
                }
                l2.count(took, r.is_ok());
                if took > STALL {
                    // give a stuck transport time to close before the next
                    std::thread::sleep(STALL);
                }
            }
        })?;
    Ok((latest, handle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    #[test]
    fn a_stuck_publish_never_blocks_the_offerer_and_only_the_newest_is_sent() {
        let (gate_tx, gate_rx) = mpsc::channel::<()>();
        let (sent_tx, sent_rx) = mpsc::channel::<u32>();
        let (latest, handle) = spawn("test-broadcast", move |m: u32| {
            // the first publish hangs until the test opens the gate
            if m == 0 {
                gate_rx.recv().ok();
            }
            sent_tx.send(m).ok();
            Ok(())
        })
        .unwrap();
        latest.offer(0);
        // wait until the broadcaster holds 0 (the slot is empty again)
        while latest.lock().next.is_some() {
            std::thread::yield_now();
        }
        // the offerer goes on while the publish is stuck
        for m in 1..=100 {
            latest.offer(m);
        }
        assert_eq!(latest.stats().superseded, 99);
        gate_tx.send(()).unwrap();
        latest.close();
        handle.join().unwrap();
        let sent: Vec<u32> = sent_rx.iter().collect();
        assert_eq!(sent, [0, 100], "the stuck message, then only the newest");
        let s = latest.stats();
        assert_eq!((s.sent, s.superseded), (2, 99));
    }

    #[test]
    fn failed_publishes_are_counted_and_the_broadcaster_goes_on() {
        let (latest, handle) = spawn("test-broadcast", |m: u32| {
            if m.is_multiple_of(2) {
                anyhow::bail!("no route")
            }
            Ok(())
        })
        .unwrap();
        for m in 0..4 {
            latest.offer(m);
            while latest.lock().next.is_some() {
                std::thread::yield_now();
            }
        }
        latest.close();
        handle.join().unwrap();
        let s = latest.stats();
        assert_eq!(s.sent + s.stalled, 4);
        assert_eq!(s.stalled, 2);
    }
}
