//! An actor's (or an evaluator's) end of the `shm` backend: publishes trajectories, reads the
//! newest weights and the control messages addressed to it.

use super::*;

/// An actor's end.
pub struct ShmActor {
    config: TransportConfig,
    actor_id: u32,
    services: Services,
    trajectories: Publisher<Svc, [u8], ()>,
    trajectories_ready: Notifier<Svc>,
    weights: Subscriber<Svc, [u8], ()>,
    weights_ready: Listener<Svc>,
    control: Subscriber<Svc, [u8], ()>,
    metrics: TransportMetrics,
}

impl std::fmt::Debug for ShmActor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmActor").field("actor_id", &self.actor_id).finish()
    }
}

impl ShmActor {
    pub fn open(
        config: &TransportConfig,
        actor_id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let node_name = format!("{}/actor/{actor_id}", config.shm.service_prefix);
        Self::open_named(config, actor_id, &node_name, metrics)
    }

    /// The endpoint of evaluator `id`: an actor's endpoint under a node name the learner does
    /// not count as an actor (`{prefix}/evaluator/{id}`); it only receives weights.
    pub fn open_evaluator(
        config: &TransportConfig,
        id: u32,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let node_name = format!("{}/evaluator/{id}", config.shm.service_prefix);
        Self::open_named(config, id, &node_name, metrics)
    }

    fn open_named(
        config: &TransportConfig,
        actor_id: u32,
        node_name: &str,
        metrics: TransportMetrics,
    ) -> Result<Self, TransportError> {
        let services = Services::open(config, node_name)?;
        let timeout = Duration::from_millis(config.send_timeout_ms);
        let trajectories = services
            .trajectories
            .publisher_builder()
            .initial_max_slice_len(config.max_trajectory_bytes)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time > timeout {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    if info.elapsed_time > BACKPRESSURE_SPIN {
                        std::thread::sleep(BACKPRESSURE_NAP);
                    }
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| err("creating the trajectory publisher", e))?;
        let trajectories_ready = services
            .trajectories_ready
            .notifier_builder()
            .create()
            .map_err(|e| err("creating the trajectory notifier", e))?;
        let weights = services
            .weights
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| err("creating the weights subscriber", e))?;
        let weights_ready = services
            .weights_ready
            .listener_builder()
            .create()
            .map_err(|e| err("creating the weights listener", e))?;
        let control = services
            .control
            .subscriber_builder()
            .buffer_size(CONTROL_BUFFER)
            .create()
            .map_err(|e| err("creating the control subscriber", e))?;
        Ok(Self {
            config: config.clone(),
            actor_id,
            services,
            trajectories,
            trajectories_ready,
            weights,
            weights_ready,
            control,
            metrics,
        })
    }

    /// Frames sent before the learner subscribes would reach no one: wait for it (bounded).
    fn wait_for_learner(&self) -> Result<(), TransportError> {
        let timeout = Duration::from_millis(self.config.send_timeout_ms);
        let deadline = Instant::now() + timeout;
        while self.services.trajectories.dynamic_config().number_of_subscribers() == 0 {
            if Instant::now() >= deadline {
                return Err(TransportError::SendTimeout { kind: "trajectory", timeout });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }

    fn notify(&self) -> Result<(), TransportError> {
        self.trajectories_ready.notify().map(|_| ()).map_err(|e| err("notifying the learner", e))
    }
}

impl ActorTransport for ShmActor {
    fn actor_id(&self) -> u32 {
        self.actor_id
    }

    fn send_trajectory(&mut self, chunk: &TrajectoryChunk) -> Result<(), TransportError> {
        self.wait_for_learner()?;
        let len =
            send_message(&self.trajectories, &Message::Trajectory(chunk), &self.config, true)?;
        self.metrics.sent(Kind::Trajectory, len);
        self.notify()
    }

    fn send_frame(&mut self, frame: &[u8]) -> Result<(), TransportError> {
        check_size(Kind::Trajectory, frame.len(), &self.config)?;
        self.wait_for_learner()?;
        send_with(
            &self.trajectories,
            frame.len(),
            Kind::Trajectory,
            &self.config,
            true,
            &mut |out| {
                out.copy_from_slice(frame);
                Ok(())
            },
        )?;
        self.metrics.sent(Kind::Trajectory, frame.len());
        self.notify()
    }

    fn send_hello(&mut self, hello: &Hello) -> Result<(), TransportError> {
        self.wait_for_learner()?;
        let len = send_message(&self.trajectories, &Message::Hello(hello), &self.config, true)?;
        self.metrics.sent(Kind::Hello, len);
        self.notify()
    }

    fn recv_control(&mut self, timeout: Duration) -> Result<Option<Control>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(sample) =
                self.control.receive().map_err(|e| err("receiving control messages", e))?
            {
                if let Some(control) = pickfleet_transport::deliver_control(
                    sample.payload(),
                    self.actor_id,
                    &self.metrics,
                ) {
                    return Ok(Some(control));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            std::thread::sleep(left.min(CONTROL_POLL));
        }
    }

    fn recv_weights_with(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: &mut dyn FnMut(&WeightsView<'_>),
    ) -> Result<Option<u64>, TransportError> {
        let deadline = Instant::now() + timeout;
        let poll = Duration::from_millis(self.config.shm.liveness_poll_ms);
        loop {
            let mut newest = None;
            while let Some(sample) =
                self.weights.receive().map_err(|e| err("receiving weights", e))?
            {
                newest = Some(sample);
            }
            if let Some(sample) = newest
                && let Some(version) = pickfleet_transport::deliver_weights(
                    sample.payload(),
                    newer_than,
                    &self.metrics,
                    f,
                )
            {
                return Ok(Some(version));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Woken by the learner's notification; the poll bound covers history that arrives
            // with a connection update (no notification of its own).
            match self.weights_ready.timed_wait(|_| {}, left.min(poll)) {
                Ok(_) => {}
                // A signal (Ctrl-C) woke the wait: a timeout, the caller checks its stop flag.
                Err(ListenerWaitError::InterruptSignal) => return Ok(None),
                Err(e) => return Err(err("waiting for weights", e)),
            }
        }
    }
}
