//! Typed ports: the only way the cell opens iceoryx2 services.
//!
//! Each constant of [`crate::services`] opens its service with the catalogue's QoS and pairs it
//! with its event services, so senders wake their readers and nobody polls:
//!
//! - [`Sender`] / [`Receiver`] for fixed-size messages,
//! - [`SliceSender`] / [`SliceReceiver`] for a header plus a slice (clouds, trajectories),
//! - [`Client`] / [`Server`] for the supervisor's requests.
//!
//! # Waking up
//!
//! A slow consumer (the modeler waiting for a view, a server waiting for a request) calls
//! `wait(timeout)` on its port, or attaches the port's [`Listener`] to an iceoryx2 `WaitSet`
//! when it waits on several ports at once. A `WaitSet` rounds its timeouts to whole
//! milliseconds, which is fine at those rates.
//!
//! The 1 kHz loop does not use a `WaitSet`: it calls [`Receiver::wait`] on the joint-state
//! receiver directly, which blocks on the event service's socket with a microsecond timeout and
//! returns as soon as the drive's notification for the new sample arrives. The timeout is the
//! loop's staleness limit (3 ms), so a silent drive is noticed in time.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::Node;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ServiceName, ZeroCopySend, ipc};
use iceoryx2::sample::Sample;

use crate::clock::mono_now_ns;
use crate::msg::Stamped;
use crate::services::{PubSubQos, Rpc, RpcQos, SliceTopic, Topic};

/// The node type of every process of the cell.
pub type CellNode = Node<ipc::Service>;
/// A received fixed-size sample.
pub type Received<T> = Sample<ipc::Service, T, ()>;
/// A received header-plus-slice sample.
pub type ReceivedSlice<H, P> = Sample<ipc::Service, [P], H>;
/// A request a server received and has not finished answering.
pub type Request<Req, Rep> = ActiveRequest<ipc::Service, Req, (), Rep, ()>;

/// A port could not be opened.
#[derive(Debug, thiserror::Error)]
#[error(
    "cannot open the {port} of service {service}: {detail}; if another process opened it with \
     other settings, all processes of the cell must run the same sandcell build"
)]
pub struct OpenError {
    /// Service name.
    pub service: String,
    /// What was being opened: "service", "publisher", "event notifier", ...
    pub port: &'static str,
    /// iceoryx2's reason.
    pub detail: String,
}

/// A sample or request could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// The payload is larger than the service's static capacity.
    #[error(
        "{service}: {requested} elements exceed the service's capacity of {capacity}; \
         reduce the input (for clouds: a coarser scanner profile or a crop box)"
    )]
    OverCapacity {
        /// Service name.
        service: &'static str,
        /// Elements asked for.
        requested: usize,
        /// Elements the service holds at most.
        capacity: usize,
    },
    /// iceoryx2 refused to loan or send.
    #[error("{service}: sending failed: {detail}")]
    Transport {
        /// Service name.
        service: &'static str,
        /// iceoryx2's reason.
        detail: String,
    },
}

/// A sample, request or reply could not be received.
#[derive(Debug, thiserror::Error)]
#[error("{service}: receiving failed: {detail}")]
pub struct ReceiveError {
    /// Service name.
    pub service: &'static str,
    /// iceoryx2's reason.
    pub detail: String,
}

/// A request got no reply.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    /// Sending the request failed.
    #[error(transparent)]
    Send(#[from] SendError),
    /// Receiving the reply failed.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// No server of the service was running to take the request within the timeout.
    #[error("{service}: no server took the request within {timeout:?}; is the service running?")]
    NoServer {
        /// Service name.
        service: &'static str,
        /// How long the caller waited.
        timeout: Duration,
    },
    /// The server went away before it replied.
    #[error(
        "{service}: the server disconnected before replying; it may have crashed (check its log)"
    )]
    Disconnected {
        /// Service name.
        service: &'static str,
    },
    /// No reply within the timeout.
    #[error(
        "{service}: no reply within {timeout:?}; is the service running? (check its heartbeat)"
    )]
    Timeout {
        /// Service name.
        service: &'static str,
        /// How long the caller waited.
        timeout: Duration,
    },
}

fn service_name(name: &str, port: &'static str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|e| OpenError {
        service: name.to_owned(),
        port,
        detail: format!("{e:?}"),
    })
}

fn open_err(service: &str, port: &'static str, detail: impl Debug) -> OpenError {
    OpenError { service: service.to_owned(), port, detail: format!("{detail:?}") }
}

fn open_event(
    node: &CellNode,
    name: &str,
    max: usize,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, OpenError> {
    node.service_builder(&service_name(name, "event service")?)
        .event()
        .max_notifiers(max)
        .max_listeners(max)
        .max_nodes(max + 8)
        .open_or_create()
        .map_err(|e| open_err(name, "event service", e))
}

fn open_notifier(
    node: &CellNode,
    name: &str,
    max: usize,
) -> Result<Notifier<ipc::Service>, OpenError> {
    open_event(node, name, max)?
        .notifier_builder()
        .create()
        .map_err(|e| open_err(name, "event notifier", e))
}

fn open_listener(
    node: &CellNode,
    name: &str,
    max: usize,
) -> Result<Listener<ipc::Service>, OpenError> {
    open_event(node, name, max)?
        .listener_builder()
        .create()
        .map_err(|e| open_err(name, "event listener", e))
}

/// Ports per event service: every publisher may notify every subscriber's listener.
fn event_ports(qos: &PubSubQos) -> usize {
    qos.max_publishers.max(qos.max_subscribers)
}

fn rpc_event_ports(qos: &RpcQos) -> usize {
    qos.max_clients.max(qos.max_servers)
}

/// Blocks until a notification arrives, `timeout` passes or a signal interrupts the wait; true
/// if a notification arrived. An interrupting signal is not an error: the caller's loop checks
/// its shutdown flag next.
fn wait_on(
    listener: &Listener<ipc::Service>,
    service: &'static str,
    timeout: Duration,
) -> Result<bool, ReceiveError> {
    use iceoryx2::port::listener::ListenerWaitError;
    let mut woke = false;
    match listener.timed_wait(|_| woke = true, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(woke),
        Err(e) => Err(ReceiveError { service, detail: format!("{e:?}") }),
    }
}

/// A bounded spin before a blocking wait: the hand-off between lockstep partners.
///
/// In lockstep the simulator and the controller take turns, one waiting while the other works
/// for microseconds. A blocked wait costs both sides a trip through the kernel and the
/// scheduler (the notification must wake a sleeping process, on a virtual machine an idle
/// virtual CPU as well); a waiter that looks at its port for a while first sees the sample
/// as it is published. Each look yields the CPU, so a partner that shares the CPU runs
/// meanwhile and is never starved, and after [`Spin::LOCKSTEP_LIMIT`] the wait blocks as
/// usual. A yield that takes longer than the partner's turn means other work shares the
/// CPU: then the spin costs more than it saves (every yield hands that work a time slice), so
/// the wait blocks at once and the next [`Spin::BACKOFF_WAITS`] waits block without spinning.
/// Spinning is off where it cannot help: on one CPU, and on the realtime clock, whose 1 kHz
/// processes share a pinned CPU at SCHED_FIFO, where a spin would hold off the very process it
/// waits for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spin {
    limit: Duration,
    /// Waits left to block without spinning, after the CPU was found shared.
    backoff: u32,
    /// Times the CPU was found shared.
    contended: u64,
}

impl Spin {
    /// How long a lockstep partner looks before it blocks: longer than the controller's tick
    /// and the simulator's tick in contact with their publication (about 25 µs here,
    /// docs/benchmarks.md), short beside a millisecond.
    pub const LOCKSTEP_LIMIT: Duration = Duration::from_micros(200);

    /// A yield that returns later than this handed the CPU to other work: longer than the
    /// partner's own turn (a tick in contact and its publication), shorter than the time
    /// slice the scheduler gives other work (0.75 ms and more).
    pub const CONTENDED_YIELD: Duration = Duration::from_micros(150);

    /// Waits that block without spinning after the CPU was found shared (about two seconds of
    /// cell time), before the spin is tried again.
    pub const BACKOFF_WAITS: u32 = 2000;

    /// No spin: every wait blocks at once.
    pub fn none() -> Spin {
        Spin { limit: Duration::ZERO, backoff: 0, contended: 0 }
    }

    /// The lockstep hand-off: [`Spin::LOCKSTEP_LIMIT`], if this process may run on two CPUs
    /// or more; no spin otherwise.
    pub fn lockstep() -> Spin {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpus >= 2 { Spin { limit: Self::LOCKSTEP_LIMIT, ..Spin::none() } } else { Spin::none() }
    }

    /// How many times a spin found the CPU shared with other work and backed off.
    pub fn contended(&self) -> u64 {
        self.contended
    }
}

fn stamp<T: Stamped>(value: &mut T, seq: u64) {
    let stamp = value.stamp_mut();
    stamp.seq = seq;
    stamp.publish_mono_ns = mono_now_ns();
}

macro_rules! pubsub_builder {
    ($node:expr, $name:expr, $payload:ty, $qos:expr) => {{
        let qos: &PubSubQos = $qos;
        $node
            .service_builder(&service_name($name, "service")?)
            .publish_subscribe::<$payload>()
            .max_publishers(qos.max_publishers)
            .max_subscribers(qos.max_subscribers)
            .max_nodes(qos.max_nodes)
            .history_size(qos.history_size)
            .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed_samples)
            .enable_safe_overflow(qos.safe_overflow)
    }};
}

// ---------------------------------------------------------------------------------------------
// Fixed-size messages

/// Publishes one fixed-size message type and wakes its readers.
#[derive(Debug)]
pub struct Sender<T: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
}

/// Receives one fixed-size message type.
#[derive(Debug)]
pub struct Receiver<T: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    factory: PubSubFactory<T>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
}

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// How long a send waits for a subscriber whose buffer is full (on a topic without safe
/// overflow) before it fails.
pub const STUCK_SUBSCRIBER: Duration = Duration::from_secs(2);

impl<T: Debug + Copy + ZeroCopySend + Stamped + 'static> Topic<T> {
    /// Opens a sender on this service.
    pub fn sender(&'static self, node: &CellNode) -> Result<Sender<T>, OpenError> {
        let service = pubsub_builder!(node, self.name, T, &self.qos)
            .open_or_create()
            .map_err(|e| open_err(self.name, "service", e))?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| open_err(self.name, "publisher", e))?;
        let notifier = open_notifier(node, self.name, event_ports(&self.qos))?;
        Ok(Sender { service: self.name, publisher, notifier, seq: 0 })
    }

    /// Opens a receiver with a buffer of `buffer` samples (at most the QoS maximum).
    pub fn receiver(
        &'static self,
        node: &CellNode,
        buffer: usize,
    ) -> Result<Receiver<T>, OpenError> {
        let service = pubsub_builder!(node, self.name, T, &self.qos)
            .open_or_create()
            .map_err(|e| open_err(self.name, "service", e))?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, self.qos.subscriber_max_buffer_size))
            .create()
            .map_err(|e| open_err(self.name, "subscriber", e))?;
        let listener = open_listener(node, self.name, event_ports(&self.qos))?;
        Ok(Receiver { service: self.name, factory: service, subscriber, listener })
    }
}

impl<T: Debug + Copy + ZeroCopySend + Stamped + 'static> Sender<T> {
    /// Connects receivers that opened since the last send and hands them the topic's history
    /// (a send does this by itself). A sender that waits a long time between sends, as the
    /// lockstep simulator waits for its command, calls it meanwhile, so that a receiver that
    /// starts late still gets the last sample and the cell does not wait on itself.
    pub fn connect_new_receivers(&self) -> Result<(), SendError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| SendError::Transport { service: self.service, detail: format!("{e:?}") })
    }

    /// Stamps `value` with the next sequence number and the publish time, sends it to every
    /// receiver, and wakes them. Returns the sequence number.
    pub fn send(&mut self, mut value: T) -> Result<u64, SendError> {
        let seq = self.seq + 1;
        stamp(&mut value, seq);
        let sample = self.publisher.loan_uninit().map_err(|e| self.transport(e))?;
        sample.write_payload(value).send().map_err(|e| self.transport(e))?;
        self.seq = seq;
        self.notifier.notify().map_err(|e| self.transport(e))?;
        Ok(seq)
    }

    /// Sends `value` exactly as it is, its stamp included, and wakes the receivers: for
    /// replaying a recording, whose samples keep the sequence numbers and times they were
    /// recorded with. Every other sender uses [`Sender::send`].
    pub fn send_verbatim(&mut self, value: T) -> Result<(), SendError> {
        let sample = self.publisher.loan_uninit().map_err(|e| self.transport(e))?;
        sample.write_payload(value).send().map_err(|e| self.transport(e))?;
        self.notifier.notify().map_err(|e| self.transport(e))?;
        Ok(())
    }

    /// Sequence number of the last sample sent (0: none yet).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Service name.
    pub fn service(&self) -> &'static str {
        self.service
    }

    fn transport(&self, detail: impl Debug) -> SendError {
        SendError::Transport { service: self.service, detail: format!("{detail:?}") }
    }
}

impl<T: Debug + Copy + ZeroCopySend + Stamped + 'static> Topic<T> {
    /// Publishers and subscribers of the service now; `None` if no process has opened it.
    pub fn port_counts(
        &'static self,
        node: &CellNode,
    ) -> Result<Option<(usize, usize)>, OpenError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        use iceoryx2::service::port_factory::PortFactory as _;
        match pubsub_builder!(node, self.name, T, &self.qos).open() {
            Ok(service) => {
                let dynamic = service.dynamic_config();
                Ok(Some((dynamic.number_of_publishers(), dynamic.number_of_subscribers())))
            }
            Err(PublishSubscribeOpenError::DoesNotExist) => Ok(None),
            Err(e) => Err(open_err(self.name, "service", e)),
        }
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Receiver<T> {
    /// The oldest unread sample, if any.
    pub fn receive(&self) -> Result<Option<Received<T>>, ReceiveError> {
        self.subscriber
            .receive()
            .map_err(|e| ReceiveError { service: self.service, detail: format!("{e:?}") })
    }

    /// Reads every unread sample and returns a copy of the newest, if any.
    pub fn latest(&self) -> Result<Option<T>, ReceiveError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(*sample.payload());
        }
        Ok(newest)
    }

    /// Blocks until a sender announces a sample or `timeout` passes; true if woken by a sender.
    /// Read with [`Receiver::receive`] afterwards (and before waiting again).
    pub fn wait(&self, timeout: Duration) -> Result<bool, ReceiveError> {
        wait_on(&self.listener, self.service, timeout)
    }

    /// As [`Receiver::wait`], after looking for an unread sample for a while first, as `spin`
    /// says ([`Spin`]); true if a sample is there or a sender woke the wait.
    pub fn wait_spinning(&self, spin: &mut Spin, timeout: Duration) -> Result<bool, ReceiveError> {
        if spin.limit.is_zero() {
            return wait_on(&self.listener, self.service, timeout);
        }
        let has_samples = || {
            self.subscriber
                .has_samples()
                .map_err(|e| ReceiveError { service: self.service, detail: format!("{e:?}") })
        };
        let started = std::time::Instant::now();
        let limit = if spin.backoff > 0 {
            spin.backoff -= 1;
            Duration::ZERO
        } else {
            spin.limit.min(timeout)
        };
        loop {
            if has_samples()? {
                // The sample's notification is left pending: while it is, iceoryx2's notifier
                // sets its event bit without a syscall, so a partner that never has to block
                // is never woken through the kernel.
                return Ok(true);
            }
            if started.elapsed() >= limit {
                break;
            }
            let before = std::time::Instant::now();
            std::thread::yield_now();
            if before.elapsed() > Spin::CONTENDED_YIELD {
                spin.backoff = Spin::BACKOFF_WAITS;
                spin.contended += 1;
                if has_samples()? {
                    return Ok(true);
                }
                break;
            }
        }
        // Block. A notification left pending by an earlier look ends a wait at once, for a
        // sample already read: wait again for the next one.
        loop {
            let left = timeout.saturating_sub(started.elapsed());
            let woke = wait_on(&self.listener, self.service, left)?;
            if !woke || has_samples()? || left.is_zero() {
                return Ok(woke);
            }
        }
    }

    /// The event listener, to attach to a `WaitSet`.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Service name.
    pub fn service(&self) -> &'static str {
        self.service
    }

    /// The id of the publisher that sent `sample`: iceoryx2's, unique on the machine for the
    /// publisher's life, and nothing a sender writes into a sample.
    pub fn publisher_id(&self, sample: &Received<T>) -> u128 {
        sample.header().publisher_id().value()
    }

    /// The pid of the process that the publisher of `sample` was opened in, as iceoryx2
    /// recorded it when the publisher was created; `None` once that publisher is gone.
    pub fn publisher_pid(&self, sample: &Received<T>) -> Option<u32> {
        use iceoryx2::prelude::CallbackProgression;
        use iceoryx2::service::port_factory::PortFactory as _;
        let id = sample.header().publisher_id();
        let mut pid = None;
        self.factory.dynamic_config().list_publishers(|details| {
            if details.publisher_id != id {
                return CallbackProgression::Continue;
            }
            pid = details.node_id.pid::<ipc::Service>().ok().map(|p| p.value() as u32);
            CallbackProgression::Stop
        });
        pid
    }
}

// ---------------------------------------------------------------------------------------------
// Header plus slice

/// Publishes a header plus a slice (clouds, trajectories) and wakes its readers.
#[derive(Debug)]
pub struct SliceSender<H: Debug + ZeroCopySend + 'static, P: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    capacity: usize,
    publisher: Publisher<ipc::Service, [P], H>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
}

/// Receives a header plus a slice.
#[derive(Debug)]
pub struct SliceReceiver<H: Debug + ZeroCopySend + 'static, P: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    subscriber: Subscriber<ipc::Service, [P], H>,
    listener: Listener<ipc::Service>,
}

impl<H, P> SliceTopic<H, P>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + Default + ZeroCopySend + 'static,
{
    /// Publishers and subscribers of the service now; `None` if no process has opened it.
    pub fn port_counts(
        &'static self,
        node: &CellNode,
    ) -> Result<Option<(usize, usize)>, OpenError> {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        use iceoryx2::service::port_factory::PortFactory as _;
        match pubsub_builder!(node, self.name, [P], &self.qos).user_header::<H>().open() {
            Ok(service) => {
                let dynamic = service.dynamic_config();
                Ok(Some((dynamic.number_of_publishers(), dynamic.number_of_subscribers())))
            }
            Err(PublishSubscribeOpenError::DoesNotExist) => Ok(None),
            Err(e) => Err(open_err(self.name, "service", e)),
        }
    }

    /// Opens a sender. Its shared memory for the largest slice is allocated now.
    pub fn sender(&'static self, node: &CellNode) -> Result<SliceSender<H, P>, OpenError> {
        let service = pubsub_builder!(node, self.name, [P], &self.qos)
            .user_header::<H>()
            .open_or_create()
            .map_err(|e| open_err(self.name, "service", e))?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(self.qos.max_slice_len)
            .allocation_strategy(iceoryx2::prelude::AllocationStrategy::Static)
            .max_loaned_samples(1)
            // Without safe overflow a full subscriber makes the send wait; one that has not
            // taken a sample for this long is treated as stuck, so the send fails instead of
            // hanging its publisher.
            .set_backpressure_handler(|info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time < STUCK_SUBSCRIBER {
                    iceoryx2::port::BackpressureAction::Retry
                } else {
                    iceoryx2::port::BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| open_err(self.name, "publisher", e))?;
        let notifier = open_notifier(node, self.name, event_ports(&self.qos))?;
        Ok(SliceSender {
            service: self.name,
            capacity: self.qos.max_slice_len,
            publisher,
            notifier,
            seq: 0,
        })
    }

    /// Opens a receiver with a buffer of `buffer` samples (at most the QoS maximum).
    pub fn receiver(
        &'static self,
        node: &CellNode,
        buffer: usize,
    ) -> Result<SliceReceiver<H, P>, OpenError> {
        let service = pubsub_builder!(node, self.name, [P], &self.qos)
            .user_header::<H>()
            .open_or_create()
            .map_err(|e| open_err(self.name, "service", e))?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, self.qos.subscriber_max_buffer_size))
            .create()
            .map_err(|e| open_err(self.name, "subscriber", e))?;
        let listener = open_listener(node, self.name, event_ports(&self.qos))?;
        Ok(SliceReceiver { service: self.name, subscriber, listener })
    }
}

/// A sample loaned from a [`SliceSender`], to be filled in place.
pub struct SliceLoan<'a, H, P>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    sender: &'a mut SliceSender<H, P>,
    sample:
        iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, [core::mem::MaybeUninit<P>], H>,
}

impl<H, P> SliceSender<H, P>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    /// Delivers the service's history to receivers that connected since the last send (a
    /// send does this by itself); see [`Sender::connect_new_receivers`].
    pub fn connect_new_receivers(&self) -> Result<(), SendError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| SendError::Transport { service: self.service, detail: format!("{e:?}") })
    }

    /// Loans a sample of `len` elements in shared memory. Fails with
    /// [`SendError::OverCapacity`] when `len` is above the service's capacity.
    pub fn loan(&mut self, len: usize) -> Result<SliceLoan<'_, H, P>, SendError> {
        if len > self.capacity {
            return Err(SendError::OverCapacity {
                service: self.service,
                requested: len,
                capacity: self.capacity,
            });
        }
        let sample = self.publisher.loan_slice_uninit(len).map_err(|e| self.transport(e))?;
        Ok(SliceLoan { sender: self, sample })
    }

    /// Writes `len` elements produced by `element(i)` straight into shared memory (no copy in
    /// the sender's own memory), then stamps and sends `header` and wakes the readers.
    pub fn send_from_fn(
        &mut self,
        header: H,
        len: usize,
        element: impl FnMut(usize) -> P,
    ) -> Result<u64, SendError> {
        self.loan(len)?.send_from_fn(header, element)
    }

    /// Copies `elements` into shared memory, then stamps and sends `header` and wakes the
    /// readers.
    pub fn send_from_slice(&mut self, header: H, elements: &[P]) -> Result<u64, SendError> {
        let loan = self.loan_copy(elements)?;
        // SAFETY: `loan_copy` wrote every element.
        unsafe { loan.send_assume_init(header) }
    }

    /// A loan of `elements.len()` elements with `elements` copied in.
    fn loan_copy(&mut self, elements: &[P]) -> Result<SliceLoan<'_, H, P>, SendError> {
        let mut loan = self.loan(elements.len())?;
        // SAFETY: `MaybeUninit<P>` has the layout of `P`.
        let source = unsafe {
            core::slice::from_raw_parts(
                elements.as_ptr().cast::<core::mem::MaybeUninit<P>>(),
                elements.len(),
            )
        };
        loan.elements_mut().copy_from_slice(source);
        Ok(loan)
    }

    /// Sends `header` and `elements` exactly as they are, the header's stamp included: for
    /// replaying a recording (see [`Sender::send_verbatim`]).
    pub fn send_verbatim(&mut self, header: H, elements: &[P]) -> Result<(), SendError> {
        let SliceLoan { sender, sample } = self.loan_copy(elements)?;
        // SAFETY: `loan_copy` wrote every element.
        let mut sample = unsafe { sample.assume_init() };
        *sample.user_header_mut() = header;
        sample.send().map_err(|e| sender.transport(e))?;
        sender.notifier.notify().map_err(|e| sender.transport(e))?;
        Ok(())
    }

    /// Most elements one sample holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sequence number of the last sample sent (0: none yet).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Service name.
    pub fn service(&self) -> &'static str {
        self.service
    }

    fn transport(&self, detail: impl Debug) -> SendError {
        SendError::Transport { service: self.service, detail: format!("{detail:?}") }
    }
}

impl<H, P> Debug for SliceLoan<'_, H, P>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SliceLoan")
            .field("service", &self.sender.service)
            .field("len", &self.sample.payload().len())
            .finish()
    }
}

impl<H, P> SliceLoan<'_, H, P>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    /// The loaned elements, in shared memory.
    pub fn elements_mut(&mut self) -> &mut [core::mem::MaybeUninit<P>] {
        self.sample.payload_mut()
    }

    /// Fills every element with `element(i)`, then stamps and sends `header`.
    pub fn send_from_fn(
        self,
        header: H,
        element: impl FnMut(usize) -> P,
    ) -> Result<u64, SendError> {
        let SliceLoan { sender, sample } = self;
        let sample = sample.write_from_fn(element);
        finish_slice(sender, sample, header)
    }

    /// Stamps and sends `header` with the elements as they are.
    ///
    /// # Safety
    /// Every element must be initialised: written through [`SliceLoan::elements_mut`], or
    /// written by this sender into the same shared-memory chunk when it was loaned before (the
    /// chunk is this publisher's own memory; subscribers only read it).
    pub unsafe fn send_assume_init(self, header: H) -> Result<u64, SendError> {
        let SliceLoan { sender, sample } = self;
        // SAFETY: guaranteed by the caller.
        let sample = unsafe { sample.assume_init() };
        finish_slice(sender, sample, header)
    }
}

/// Stamps the header at the moment of sending, sends, and wakes the readers.
fn finish_slice<H, P>(
    sender: &mut SliceSender<H, P>,
    mut sample: iceoryx2::sample_mut::SampleMut<ipc::Service, [P], H>,
    mut header: H,
) -> Result<u64, SendError>
where
    H: Debug + Copy + Default + ZeroCopySend + Stamped + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    let seq = sender.seq + 1;
    stamp(&mut header, seq);
    *sample.user_header_mut() = header;
    sample.send().map_err(|e| sender.transport(e))?;
    sender.seq = seq;
    sender.notifier.notify().map_err(|e| sender.transport(e))?;
    Ok(seq)
}

impl<H, P> SliceReceiver<H, P>
where
    H: Debug + Copy + ZeroCopySend + 'static,
    P: Debug + Copy + ZeroCopySend + 'static,
{
    /// The oldest unread sample, if any: `user_header()` is the header, `payload()` the slice.
    pub fn receive(&self) -> Result<Option<ReceivedSlice<H, P>>, ReceiveError> {
        self.subscriber
            .receive()
            .map_err(|e| ReceiveError { service: self.service, detail: format!("{e:?}") })
    }

    /// Blocks until a sender announces a sample or `timeout` passes; true if woken by a sender.
    pub fn wait(&self, timeout: Duration) -> Result<bool, ReceiveError> {
        wait_on(&self.listener, self.service, timeout)
    }

    /// The event listener, to attach to a `WaitSet`.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}

// ---------------------------------------------------------------------------------------------
// Request-response

/// Sends requests to one service and waits for its replies.
#[derive(Debug)]
pub struct Client<Req: Debug + ZeroCopySend + 'static, Rep: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    client: iceoryx2::port::client::Client<ipc::Service, Req, (), Rep, ()>,
    request_notifier: Notifier<ipc::Service>,
    reply_listener: Listener<ipc::Service>,
}

/// Answers the requests of one service.
#[derive(Debug)]
pub struct Server<Req: Debug + ZeroCopySend + 'static, Rep: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    server: iceoryx2::port::server::Server<ipc::Service, Req, (), Rep, ()>,
    request_listener: Listener<ipc::Service>,
    reply_notifier: Notifier<ipc::Service>,
}

/// A request in flight: its replies arrive here.
#[derive(Debug)]
pub struct Pending<Req: Debug + ZeroCopySend + 'static, Rep: Debug + ZeroCopySend + 'static> {
    service: &'static str,
    inner: PendingResponse<ipc::Service, Req, (), Rep, ()>,
}

macro_rules! rpc_open_builder {
    ($node:expr, $name:expr, $req:ty, $rep:ty, $qos:expr) => {{
        let qos: &RpcQos = $qos;
        $node
            .service_builder(&service_name($name, "service")?)
            .request_response::<$req, $rep>()
            .max_clients(qos.max_clients)
            .max_servers(qos.max_servers)
            .max_nodes(qos.max_nodes)
            .max_active_requests_per_client(qos.max_active_requests_per_client)
            .max_response_buffer_size(qos.max_response_buffer_size)
            .enable_safe_overflow_for_requests(false)
            .enable_safe_overflow_for_responses(false)
    }};
}

macro_rules! rpc_builder {
    ($node:expr, $name:expr, $req:ty, $rep:ty, $qos:expr) => {{
        rpc_open_builder!($node, $name, $req, $rep, $qos)
            .open_or_create()
            .map_err(|e| open_err($name, "service", e))?
    }};
}

impl<Req, Rep> Rpc<Req, Rep>
where
    Req: Debug + Copy + ZeroCopySend + 'static,
    Rep: Debug + Copy + ZeroCopySend + 'static,
{
    /// Clients and servers of the service now; `None` if no process has opened it.
    pub fn port_counts(
        &'static self,
        node: &CellNode,
    ) -> Result<Option<(usize, usize)>, OpenError> {
        use iceoryx2::service::builder::request_response::RequestResponseOpenError;
        use iceoryx2::service::port_factory::PortFactory as _;
        match rpc_open_builder!(node, self.name, Req, Rep, &self.qos).open() {
            Ok(service) => {
                let dynamic = service.dynamic_config();
                Ok(Some((dynamic.number_of_clients(), dynamic.number_of_servers())))
            }
            Err(RequestResponseOpenError::DoesNotExist) => Ok(None),
            Err(e) => Err(open_err(self.name, "service", e)),
        }
    }
}

impl<Req, Rep> Rpc<Req, Rep>
where
    Req: Debug + Copy + ZeroCopySend + 'static,
    Rep: Debug + Copy + ZeroCopySend + 'static,
{
    /// Opens a client.
    pub fn client(&'static self, node: &CellNode) -> Result<Client<Req, Rep>, OpenError> {
        let service = rpc_builder!(node, self.name, Req, Rep, &self.qos);
        let client =
            service.client_builder().create().map_err(|e| open_err(self.name, "client", e))?;
        let ports = rpc_event_ports(&self.qos);
        Ok(Client {
            service: self.name,
            client,
            request_notifier: open_notifier(node, self.name, ports)?,
            reply_listener: open_listener(node, &self.reply_event_name(), ports)?,
        })
    }

    /// Opens a server.
    pub fn server(&'static self, node: &CellNode) -> Result<Server<Req, Rep>, OpenError> {
        let service = rpc_builder!(node, self.name, Req, Rep, &self.qos);
        let server =
            service.server_builder().create().map_err(|e| open_err(self.name, "server", e))?;
        let ports = rpc_event_ports(&self.qos);
        Ok(Server {
            service: self.name,
            server,
            request_listener: open_listener(node, self.name, ports)?,
            reply_notifier: open_notifier(node, &self.reply_event_name(), ports)?,
        })
    }
}

impl<Req, Rep> Client<Req, Rep>
where
    Req: Debug + Copy + ZeroCopySend + 'static,
    Rep: Debug + Copy + ZeroCopySend + 'static,
{
    /// Sends a request and wakes the server; the replies arrive on the returned [`Pending`].
    pub fn request(&self, request: Req) -> Result<Pending<Req, Rep>, SendError> {
        let transport = |e: &dyn Debug| SendError::Transport {
            service: self.service,
            detail: format!("{e:?}"),
        };
        let inner = self.client.send_copy(request).map_err(|e| transport(&e))?;
        self.request_notifier.notify().map_err(|e| transport(&e))?;
        Ok(Pending { service: self.service, inner })
    }

    /// Sends a request and waits up to `timeout` for its first reply. A request that reached no
    /// server (the service is still starting) is sent again until one takes it.
    pub fn call(&self, request: Req, timeout: Duration) -> Result<Rep, CallError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let pending = self.request(request)?;
            if pending.inner.number_of_server_connections() > 0 {
                let left = deadline.saturating_duration_since(std::time::Instant::now());
                return self.wait_reply(&pending, left);
            }
            if std::time::Instant::now() >= deadline {
                return Err(CallError::NoServer { service: self.service, timeout });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits up to `timeout` for the next reply to `pending`.
    pub fn wait_reply(
        &self,
        pending: &Pending<Req, Rep>,
        timeout: Duration,
    ) -> Result<Rep, CallError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            // Whether the server is still there, asked before the look for a reply: a server
            // drops the request once it has replied, so a reply sent before it went is found.
            let connected = pending.is_connected();
            if let Some(reply) = pending.receive()? {
                return Ok(reply);
            }
            if !connected {
                return Err(CallError::Disconnected { service: self.service });
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Err(CallError::Timeout { service: self.service, timeout });
            }
            wait_on(
                &self.reply_listener,
                self.service,
                (deadline - now).min(Duration::from_millis(50)),
            )?;
        }
    }
}

impl<Req, Rep> Pending<Req, Rep>
where
    Req: Debug + Copy + ZeroCopySend + 'static,
    Rep: Debug + Copy + ZeroCopySend + 'static,
{
    /// The next reply, if one arrived.
    pub fn receive(&self) -> Result<Option<Rep>, ReceiveError> {
        self.inner
            .receive()
            .map(|reply| reply.map(|r| *r.payload()))
            .map_err(|e| ReceiveError { service: self.service, detail: format!("{e:?}") })
    }

    /// True while a server is connected to answer it.
    pub fn is_connected(&self) -> bool {
        self.inner.is_connected()
    }

    /// True if the request reached at least one server.
    pub fn reached_a_server(&self) -> bool {
        self.inner.number_of_server_connections() > 0
    }
}

impl<Req, Rep> Server<Req, Rep>
where
    Req: Debug + Copy + ZeroCopySend + 'static,
    Rep: Debug + Copy + ZeroCopySend + 'static,
{
    /// The oldest unanswered request, if any. Keep it until its last reply is sent.
    pub fn receive(&self) -> Result<Option<Request<Req, Rep>>, ReceiveError> {
        self.server
            .receive()
            .map_err(|e| ReceiveError { service: self.service, detail: format!("{e:?}") })
    }

    /// Sends one reply to `request` and wakes the clients.
    pub fn reply(&self, request: &Request<Req, Rep>, reply: Rep) -> Result<(), SendError> {
        let transport = |e: &dyn Debug| SendError::Transport {
            service: self.service,
            detail: format!("{e:?}"),
        };
        request.send_copy(reply).map_err(|e| transport(&e))?;
        self.reply_notifier.notify().map_err(|e| transport(&e))?;
        Ok(())
    }

    /// Blocks until a client announces a request or `timeout` passes; true if woken by one.
    pub fn wait(&self, timeout: Duration) -> Result<bool, ReceiveError> {
        wait_on(&self.request_listener, self.service, timeout)
    }

    /// The event listener, to attach to a `WaitSet`.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.request_listener
    }
}

/// Publishers and subscribers (clients and servers for request-response) of a catalogue
/// service now: `Ok(None)` if it is not in the catalogue or no process has opened it.
pub fn port_counts(node: &CellNode, name: &str) -> Result<Option<(usize, usize)>, OpenError> {
    use crate::services::*;
    macro_rules! dispatch {
        ($($service:ident),+ $(,)?) => {
            $(if name == $service.name { return $service.port_counts(node); })+
        };
    }
    dispatch!(
        JOINT_STATE,
        JOINT_COMMAND,
        WRENCH,
        SENSOR_STATUS,
        SCANNER_CLOUD,
        OBJECT_MODEL,
        MERGED_CLOUD,
        TRAJECTORY,
        CONTROLLER_STATUS,
        INSPECTION,
        CELL_STATE,
        HEARTBEAT,
        SCANNER_COMMAND,
        MODELER_COMMAND,
        PLANNER_COMMAND,
        CONTROLLER_COMMAND,
        INSPECTOR_COMMAND,
        ROBOT_COMMAND,
        SENSOR_COMMAND,
        SUPERVISOR_COMMAND,
    );
    Ok(None)
}
