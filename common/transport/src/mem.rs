//! The `mem` backend: learner and actors in one process, sharing a [`MemHub`]. Frames are real
//! wire frames (so refusals and byte counts behave as on the other backends); the trajectory
//! queue is bounded (senders block when it is full), the weights slot holds the newest frame,
//! shared by all actors without copying; each actor has a control inbox.

use super::{
    ActorTransport, Incoming, LearnerTransport, PeerEvent, TransportError, TransportMetrics,
    check_size,
};
use crate::wire::{Control, Hello, Kind, Message, TrajectoryChunk, WeightsBuffer, WeightsView};
use pickfleet_config::TransportConfig;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The in-process meeting point of one learner and its actors (clone to share).
#[derive(Debug, Clone)]
pub struct MemHub {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    config: TransportConfig,
    queue: Mutex<VecDeque<Vec<u8>>>,
    queue_not_empty: Condvar,
    queue_not_full: Condvar,
    weights: Mutex<Option<(u64, Arc<Vec<u8>>)>>,
    weights_changed: Condvar,
    events: Mutex<Vec<PeerEvent>>,
    /// Control frames waiting for each actor.
    controls: Mutex<HashMap<u32, VecDeque<Vec<u8>>>>,
    control_arrived: Condvar,
}

/// Control frames an actor's inbox keeps; older ones are dropped (the learner never waits).
const CONTROL_INBOX: usize = 16;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding these locks leaves plain data behind; keep going.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl MemHub {
    pub fn new(config: &TransportConfig) -> Self {
        Self {
            inner: Arc::new(Inner {
                config: config.clone(),
                queue: Mutex::new(VecDeque::new()),
                queue_not_empty: Condvar::new(),
                queue_not_full: Condvar::new(),
                weights: Mutex::new(None),
                weights_changed: Condvar::new(),
                events: Mutex::new(Vec::new()),
                controls: Mutex::new(HashMap::new()),
                control_arrived: Condvar::new(),
            }),
        }
    }

    /// The learner's endpoint.
    pub fn learner(&self, metrics: TransportMetrics) -> Result<MemLearner, TransportError> {
        Ok(MemLearner { hub: self.clone(), metrics })
    }

    /// The endpoint of actor `actor_id`; the learner sees it join now and leave when dropped.
    pub fn actor(&self, actor_id: u32, metrics: TransportMetrics) -> MemActor {
        lock(&self.inner.events).push(PeerEvent::Joined(actor_id));
        MemActor { hub: self.clone(), actor_id, metrics }
    }

    /// Queue capacity: `trajectory_queue` chunks per possible actor.
    fn capacity(&self) -> usize {
        self.inner.config.trajectory_queue * self.inner.config.max_actors
    }
}

/// The learner's end of a [`MemHub`].
#[derive(Debug)]
pub struct MemLearner {
    hub: MemHub,
    metrics: TransportMetrics,
}

impl LearnerTransport for MemLearner {
    fn recv_with(
        &mut self,
        timeout: Duration,
        f: &mut dyn FnMut(Incoming<'_>),
    ) -> Result<bool, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let frame = {
                let inner = &self.hub.inner;
                let mut queue = lock(&inner.queue);
                loop {
                    if let Some(frame) = queue.pop_front() {
                        break frame;
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Ok(false);
                    }
                    queue = inner
                        .queue_not_empty
                        .wait_timeout(queue, left)
                        .map(|(q, _)| q)
                        .unwrap_or_else(|p| p.into_inner().0);
                }
            };
            self.hub.inner.queue_not_full.notify_one();
            if super::deliver_incoming(&frame, &self.metrics, f) {
                return Ok(true);
            }
        }
    }

    fn publish_weights(&mut self, weights: &WeightsBuffer) -> Result<(), TransportError> {
        let msg = Message::Weights(weights);
        let frame = msg.encode()?;
        check_size(Kind::Weights, frame.len(), &self.hub.inner.config)?;
        self.metrics.sent(Kind::Weights, frame.len());
        *lock(&self.hub.inner.weights) = Some((weights.version(), Arc::new(frame)));
        self.hub.inner.weights_changed.notify_all();
        Ok(())
    }

    fn poll_peers(&mut self) -> Result<Vec<PeerEvent>, TransportError> {
        Ok(std::mem::take(&mut *lock(&self.hub.inner.events)))
    }

    fn send_control(&mut self, control: &Control) -> Result<(), TransportError> {
        let frame = Message::Control(control).encode()?;
        self.metrics.sent(Kind::Control, frame.len());
        let mut controls = lock(&self.hub.inner.controls);
        let inbox = controls.entry(control.to).or_default();
        if inbox.len() >= CONTROL_INBOX {
            inbox.pop_front();
        }
        inbox.push_back(frame);
        drop(controls);
        self.hub.inner.control_arrived.notify_all();
        Ok(())
    }
}

/// An actor's end of a [`MemHub`].
#[derive(Debug)]
pub struct MemActor {
    hub: MemHub,
    actor_id: u32,
    metrics: TransportMetrics,
}

impl Drop for MemActor {
    fn drop(&mut self) {
        lock(&self.hub.inner.events).push(PeerEvent::Left(self.actor_id));
    }
}

impl MemActor {
    fn push(&self, kind: Kind, frame: Vec<u8>) -> Result<(), TransportError> {
        let inner = &self.hub.inner;
        let timeout = Duration::from_millis(inner.config.send_timeout_ms);
        let deadline = Instant::now() + timeout;
        let size = frame.len();
        let mut queue = lock(&inner.queue);
        while queue.len() >= self.hub.capacity() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(TransportError::SendTimeout { kind: kind.name(), timeout });
            }
            queue = inner
                .queue_not_full
                .wait_timeout(queue, left)
                .map(|(q, _)| q)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        queue.push_back(frame);
        drop(queue);
        inner.queue_not_empty.notify_one();
        self.metrics.sent(kind, size);
        Ok(())
    }
}

impl ActorTransport for MemActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError> {
        let frame = Message::Trajectory(chunk).encode()?;
        check_size(Kind::Trajectory, frame.len(), &self.hub.inner.config)?;
        self.push(Kind::Trajectory, frame)
    }

    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError> {
        check_size(Kind::Trajectory, frame.len(), &self.hub.inner.config)?;
        self.push(Kind::Trajectory, frame.to_vec())
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        self.push(Kind::Hello, Message::Hello(hello).encode()?)
    }

    fn recv_control(&mut self, timeout: Duration) -> Result<Option<Control>, TransportError> {
        let inner = &self.hub.inner;
        let deadline = Instant::now() + timeout;
        let mut controls = lock(&inner.controls);
        loop {
            while let Some(frame) = controls.get_mut(&self.actor_id).and_then(VecDeque::pop_front) {
                if let Some(control) = super::deliver_control(&frame, self.actor_id, &self.metrics)
                {
                    return Ok(Some(control));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            controls = inner
                .control_arrived
                .wait_timeout(controls, left)
                .map(|(c, _)| c)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        let inner = &self.hub.inner;
        let deadline = Instant::now() + timeout;
        let is_new = |slot: &Option<(u64, Arc<Vec<u8>>)>| {
            slot.as_ref().is_some_and(|(v, _)| newer_than.is_none_or(|old| *v > old))
        };
        let frame = {
            let mut slot = lock(&inner.weights);
            while !is_new(&slot) {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Ok(None);
                }
                slot = inner
                    .weights_changed
                    .wait_timeout(slot, left)
                    .map(|(s, _)| s)
                    .unwrap_or_else(|p| p.into_inner().0);
            }
            Arc::clone(&slot.as_ref().expect("checked above").1)
        };
        Ok(super::deliver_weights(&frame, newer_than, &self.metrics, f))
    }
}
