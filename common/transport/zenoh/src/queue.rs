//! The zenoh learner's trajectory queue: bounded per sending key (`traj/{id}`: per actor, as the
//! shm backend's queues are) and in all. One FIFO shared by every actor and sized for the most
//! actors a learner serves let a single fast actor fill it with chunks many versions older than
//! the learner's weights (in a 60-minute soak 69 % of them were dropped for policy lag); bounded
//! per key, an actor is held back after `per_key` chunks whatever the fleet's size.
//!
//! zenoh hands samples over on its receive threads, so [`KeyedQueue::push`] blocks while the
//! sender's share (or the whole queue) is full: zenoh stops reading that link, TCP pushes back
//! and the actor's `CongestionControl::Block` put waits — nothing is dropped. The learner's
//! [`KeyedQueue::pop_timeout`] takes the oldest item of any key and wakes the blocked pushes;
//! [`KeyedQueue::close`] releases them for good when the learner goes away.

use std::collections::{HashMap, VecDeque};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// A FIFO bounded per key and in all.
#[derive(Debug)]
pub(crate) struct KeyedQueue<T> {
    state: Mutex<State<T>>,
    /// Signalled when an item is taken (a blocked push may go on) or the queue closes.
    space: Condvar,
    /// Signalled when an item arrives.
    items: Condvar,
    per_key: usize,
    total: usize,
}

#[derive(Debug)]
struct State<T> {
    queue: VecDeque<(String, T)>,
    queued: HashMap<String, usize>,
    closed: bool,
}

impl<T> KeyedQueue<T> {
    /// At most `per_key` items of one key and `total` in all (both at least 1).
    pub(crate) fn new(per_key: usize, total: usize) -> Self {
        Self {
            state: Mutex::new(State {
                queue: VecDeque::new(),
                queued: HashMap::new(),
                closed: false,
            }),
            space: Condvar::new(),
            items: Condvar::new(),
            per_key: per_key.max(1),
            total: total.max(1),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        // A panic while holding the lock leaves the queue consistent (every change is one step).
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Appends `item` under `key`, waiting while `key` has `per_key` items queued or the queue
    /// holds `total`. Returns false (and drops `item`) once the queue is closed.
    pub(crate) fn push(&self, key: String, item: T) -> bool {
        let mut state = self.lock();
        loop {
            if state.closed {
                return false;
            }
            let mine = state.queued.get(&key).copied().unwrap_or(0);
            if mine < self.per_key && state.queue.len() < self.total {
                break;
            }
            state = self.space.wait(state).unwrap_or_else(|p| p.into_inner());
        }
        *state.queued.entry(key.clone()).or_insert(0) += 1;
        state.queue.push_back((key, item));
        drop(state);
        self.items.notify_one();
        true
    }

    /// The oldest item of any key, waiting up to `timeout` for one.
    pub(crate) fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        let deadline = Instant::now() + timeout;
        let mut state = self.lock();
        loop {
            if let Some((key, item)) = state.queue.pop_front() {
                if let Some(n) = state.queued.get_mut(&key) {
                    *n -= 1;
                    if *n == 0 {
                        state.queued.remove(&key);
                    }
                }
                drop(state);
                // Pushes of several keys may be waiting; the one whose key freed up goes on.
                self.space.notify_all();
                return Some(item);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || state.closed {
                return None;
            }
            state = self.items.wait_timeout(state, left).unwrap_or_else(|p| p.into_inner()).0;
        }
    }

    /// Refuses every push from now on and releases the waiting ones.
    pub(crate) fn close(&self) {
        self.lock().closed = true;
        self.space.notify_all();
        self.items.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::KeyedQueue;
    use std::sync::Arc;
    use std::thread::JoinHandle;
    use std::time::Duration;

    const SHORT: Duration = Duration::from_millis(50);

    /// Pushes `item` under `key` on another thread (it may block).
    fn push_later(q: &Arc<KeyedQueue<i32>>, key: &'static str, item: i32) -> JoinHandle<bool> {
        let q = Arc::clone(q);
        std::thread::spawn(move || q.push(key.into(), item))
    }

    /// A key at its bound waits while another key still gets in; taking one of its items lets
    /// it go on; order is arrival order across keys.
    #[test]
    fn a_full_key_waits_while_other_keys_flow() {
        let q = Arc::new(KeyedQueue::new(2, 16));
        assert!(q.push("a".into(), 1));
        assert!(q.push("a".into(), 2));
        let blocked = push_later(&q, "a", 3);
        std::thread::sleep(SHORT);
        assert!(!blocked.is_finished(), "a third item of key a got in");
        assert!(q.push("b".into(), 10), "key b is held back by key a");
        assert_eq!(q.pop_timeout(SHORT), Some(1));
        assert!(blocked.join().expect("pusher"));
        let rest: Vec<_> = std::iter::from_fn(|| q.pop_timeout(SHORT)).collect();
        assert_eq!(rest, vec![2, 10, 3]);
    }

    /// The total bound holds across keys.
    #[test]
    fn the_whole_queue_is_bounded_too() {
        let q = Arc::new(KeyedQueue::new(8, 2));
        assert!(q.push("a".into(), 1));
        assert!(q.push("b".into(), 2));
        let blocked = push_later(&q, "c", 3);
        std::thread::sleep(SHORT);
        assert!(!blocked.is_finished(), "a third item got into a queue of 2");
        assert_eq!(q.pop_timeout(SHORT), Some(1));
        assert!(blocked.join().expect("pusher"));
    }

    /// Closing releases a waiting push (which reports it) and later pops time out empty.
    #[test]
    fn closing_releases_waiting_pushes() {
        let q = Arc::new(KeyedQueue::new(1, 1));
        assert!(q.push("a".into(), 1));
        let blocked = push_later(&q, "a", 2);
        std::thread::sleep(SHORT);
        q.close();
        assert!(!blocked.join().expect("pusher"), "a push after close was taken");
        assert!(!q.push("b".into(), 3));
        assert_eq!(q.pop_timeout(SHORT), Some(1), "what was queued before the close stays");
        assert_eq!(q.pop_timeout(SHORT), None);
    }

    /// An empty queue waits about the timeout and returns nothing.
    #[test]
    fn an_empty_queue_times_out() {
        let q: KeyedQueue<i32> = KeyedQueue::new(1, 1);
        let start = std::time::Instant::now();
        assert_eq!(q.pop_timeout(SHORT), None);
        assert!(start.elapsed() >= SHORT);
    }
}
