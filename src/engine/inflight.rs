//! Stage runs in progress, by key, so equal keys evaluated at the same time compute once.
//!
//! Tiles build in parallel (rayon), and a panel's identical tiles reach the same keys at
//! about the same moment. The first evaluation of a key claims it; a second one waits for
//! that run to finish and then reads its output from the store (a fresh hit). Stages are
//! deterministic, so who computes a key never changes a byte.
//!
//! Waiting inside rayon needs care: a thread that runs a stage may, while its own parallel
//! loop waits, steal another tile's job that reaches a key it (or a thread waiting on it)
//! holds, and waiting there could deadlock. So only a thread that is running no stage may
//! wait ([`may_wait`]): such a thread holds no claim, nobody waits for it, and the waits
//! can form no cycle. A thread inside a stage computes the key itself instead (the same
//! bytes again: wasted work, never a wrong or blocked build). While it waits, a thread
//! helps: it runs other queued rayon jobs (often the owner's own parallel work).

use std::cell::Cell;
use std::collections::HashMap;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use super::Digest;

/// The keys being computed now.
#[derive(Default)]
pub struct InFlight {
    running: Mutex<HashMap<[u8; 32], Arc<Flight>>>,
}

/// One run in progress; `done` once its owner has stored the output (or failed).
#[derive(Default)]
pub struct Flight {
    done: Mutex<bool>,
    cv: Condvar,
}

pub enum Claim<'a> {
    /// This evaluation runs the stage; dropping the guard releases the key.
    Owner(Guard<'a>),
    /// Another evaluation is running it.
    Busy(Arc<Flight>),
}

/// Releases a claimed key (and wakes its waiters) when dropped, on every path.
pub struct Guard<'a> {
    set: &'a InFlight,
    key: [u8; 32],
    flight: Arc<Flight>,
}

impl Drop for Guard<'_> {
    fn drop(&mut self) {
        if let Ok(mut m) = self.set.running.lock() {
            m.remove(&self.key);
        }
        let mut done = self.flight.done.lock().unwrap_or_else(|e| e.into_inner());
        *done = true;
        self.flight.cv.notify_all();
    }
}

impl InFlight {
    /// Claim `key`, or learn who holds it.
    pub fn claim(&self, key: &Digest) -> Claim<'_> {
        let key = *key.as_bytes();
        let mut m = self.running.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(f) = m.get(&key) {
            return Claim::Busy(f.clone());
        }
        let flight = Arc::new(Flight::default());
        m.insert(key, flight.clone());
        Claim::Owner(Guard {
            set: self,
            key,
            flight,
        })
    }
}

impl Flight {
    /// Block until the owner is done, running other rayon jobs meanwhile.
    pub fn wait(&self) {
        loop {
            if *self.done.lock().unwrap_or_else(|e| e.into_inner()) {
                return;
            }
            if let Some(rayon::Yield::Executed) = rayon::yield_now() {
                continue;
            }
            let done = self.done.lock().unwrap_or_else(|e| e.into_inner());
            if *done {
                return;
            }
            // A timeout as well as the notification: a job may have been queued meanwhile.
            let _ = self.cv.wait_timeout(done, Duration::from_millis(2));
        }
    }
}

thread_local! {
    /// How many stage runs this thread is inside (nested through rayon work stealing).
    static RUNNING: Cell<u32> = const { Cell::new(0) };
}

/// Whether this thread may wait for another's run: only when it runs no stage itself.
pub fn may_wait() -> bool {
    RUNNING.with(|r| r.get() == 0)
}

/// Marks this thread as running a stage until dropped.
pub struct RunningHere(());

impl RunningHere {
    pub fn enter() -> Self {
        RUNNING.with(|r| r.set(r.get() + 1));
        RunningHere(())
    }
}

impl Drop for RunningHere {
    fn drop(&mut self) {
        RUNNING.with(|r| r.set(r.get().saturating_sub(1)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_claim_is_busy_until_the_first_is_released() {
        let set = InFlight::default();
        let k = blake3::hash(b"k");
        let first = match set.claim(&k) {
            Claim::Owner(g) => g,
            Claim::Busy(_) => panic!("a fresh key must be free"),
        };
        let Claim::Busy(flight) = set.claim(&k) else {
            panic!("a claimed key must be busy");
        };
        assert!(matches!(
            set.claim(&blake3::hash(b"other")),
            Claim::Owner(_)
        ));
        let waiter = std::thread::spawn(move || flight.wait());
        drop(first);
        waiter.join().unwrap();
        assert!(matches!(set.claim(&k), Claim::Owner(_)), "released on drop");
    }

    #[test]
    fn a_thread_inside_a_stage_may_not_wait() {
        assert!(may_wait());
        let r = RunningHere::enter();
        assert!(!may_wait());
        drop(r);
        assert!(may_wait());
    }
}
