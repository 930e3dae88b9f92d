//! The iceoryx2 ends: [`LearnerEnd`] (creates the run's four services) and
//! [`ActorEnd`] (opens them), zero copy both ways for chunks.
//!
//! Services, sized for K actors (iceoryx2's defaults are 2 publishers, 8
//! subscribers): `chunks` (K + 1 publishers for a restarted actor, 1
//! subscriber, a buffer of 2 and 2 borrowed samples per actor connection, so
//! the learner holds all K chunks at once), `weights` (1 publisher, K + 1
//! subscribers, history 1 so that a late actor gets the latest weights),
//! and the events `chunks_ready` and `weights_ready`. Both payloads may grow
//! beyond their initial length (power-of-two reallocation).
//!
//! Every file of a run carries the run's prefix ([`ServiceNames::shm_prefix`]):
//! the learner's node, when created, removes what dead nodes of that prefix
//! left (a run killed with SIGKILL), and nothing of the run remains once
//! both ends are dropped. iceoryx2 logs at `warn` unless `IOX2_LOG_LEVEL`
//! says otherwise; it installs no signal handlers (the processes own those).
//!
//! A late actor joins by notifying `chunks_ready` with [`HELLO`]: history
//! reaches a new subscriber only when the publisher updates its connections,
//! which the learner does (and then wakes the actors) whenever it waits in
//! `receive_chunks`.

use crate::{
    answers, check_chunk, check_filled_chunk, check_weights, drop_stale, wanted, ChunkSink,
    ChunkSource, ServiceNames, TransportError, WeightsSink, WeightsSource,
};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use mlrl_shared::wire::{ChunkHeader, WeightsHeader};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The service flavour: ports are `Send`, so an end may move to a thread.
pub(crate) type Svc = ipc_threadsafe::Service;

/// `chunks_ready` event: a chunk was published.
pub const CHUNK: EventId = EventId::new(1);
/// `chunks_ready` event: an actor opened its end and wants the latest weights.
pub const HELLO: EventId = EventId::new(2);
/// `weights_ready` event: weights were published.
pub const WEIGHTS: EventId = EventId::new(1);

/// Per-connection queue and borrow limits of the pub-sub services.
const BUFFER: usize = 2;
const BORROWED: usize = 2;

/// The learner's end of a run's transport.
pub struct LearnerEnd {
    chunk_len: usize,
    weights_len: usize,
    /// Chunks of the wanted version received so far (borrowed in place).
    pending: Vec<Sample<Svc, [f64], ChunkHeader>>,
    stale: u64,
    published: bool,
    // Ports before services before the node: fields drop in this order.
    chunk_subscriber: Subscriber<Svc, [f64], ChunkHeader>,
    weights_publisher: Publisher<Svc, [f32], WeightsHeader>,
    chunks_listener: Listener<Svc>,
    weights_notifier: Notifier<Svc>,
    _chunks: publish_subscribe::PortFactory<Svc, [f64], ChunkHeader>,
    _weights: publish_subscribe::PortFactory<Svc, [f32], WeightsHeader>,
    _chunks_ready: event::PortFactory<Svc>,
    _weights_ready: event::PortFactory<Svc>,
    _node: RunNode,
}

/// One actor's end of a run's transport.
pub struct ActorEnd {
    actor: u32,
    chunk_len: usize,
    weights_len: usize,
    chunk_publisher: Publisher<Svc, [f64], ChunkHeader>,
    weights_subscriber: Subscriber<Svc, [f32], WeightsHeader>,
    chunks_notifier: Notifier<Svc>,
    weights_listener: Listener<Svc>,
    _chunks: publish_subscribe::PortFactory<Svc, [f64], ChunkHeader>,
    _weights: publish_subscribe::PortFactory<Svc, [f32], WeightsHeader>,
    _chunks_ready: event::PortFactory<Svc>,
    _weights_ready: event::PortFactory<Svc>,
    _node: RunNode,
}

/// The end's node. When dropped, and no node of the run is left, it also
/// removes the run's one file iceoryx2 never removes (the node counter of
/// the prefix, a `…_node.<version>.global_mgmt` shared-memory segment):
/// whichever end drops last sees no nodes and removes it.
pub(crate) struct RunNode {
    node: Option<Node<Svc>>,
    config: Config,
}

impl RunNode {
    pub(crate) fn get(&self) -> &Node<Svc> {
        self.node
            .as_ref()
            .expect("the node lives until the end drops")
    }
}

impl Drop for RunNode {
    fn drop(&mut self) {
        drop(self.node.take());
        let mut nodes = 0;
        let listed = Node::<Svc>::list(&self.config, |_| {
            nodes += 1;
            CallbackProgression::Continue
        });
        if listed.is_ok() && nodes == 0 {
            // SAFETY: no node of this run's prefix exists, so no process uses
            // the segment; one that starts now creates it anew.
            let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&self.config) };
        }
    }
}

/// Where iceoryx2 keeps its non-shm files (`/tmp/iceoryx2` on Linux).
pub(crate) fn iceoryx2_root() -> PathBuf {
    PathBuf::from(Config::default().global.root_path().to_string())
}

pub(crate) fn service_error(what: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Service(format!("{what}: {e:?}"))
}

/// iceoryx2's configuration for this run: its files carry the run's prefix.
fn config(names: &ServiceNames) -> Result<Config, TransportError> {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| set_log_level_from_env_or(LogLevel::Warn));
    let mut config = Config::default();
    config.global.prefix = FileName::new(names.shm_prefix().as_bytes())
        .map_err(|e| service_error("the run's file prefix", e))?;
    Ok(config)
}

pub(crate) fn node(names: &ServiceNames, name: &str) -> Result<RunNode, TransportError> {
    let node_name =
        NodeName::new(name).map_err(|e| service_error(&format!("node name {name}"), e))?;
    let config = config(names)?;
    let created = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>();
    // Wrapped before anything can fail, so that a failure still removes the
    // node counter that creating the node made.
    let mut node = RunNode { node: None, config };
    node.node = Some(created.map_err(|e| service_error(&format!("creating node {name}"), e))?);
    Ok(node)
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| service_error(&format!("service name {name}"), e))
}

/// Waits on `listener` until `deadline` or an event; the ids that fired go
/// to `seen`. `Ok(false)` when the deadline has passed.
fn wait_until(
    listener: &Listener<Svc>,
    deadline: Instant,
    mut seen: impl FnMut(EventId),
) -> Result<bool, TransportError> {
    let now = Instant::now();
    if now >= deadline {
        return Ok(false);
    }
    match listener.timed_wait(|e| seen(e.id), deadline - now) {
        Ok(_) => Ok(true),
        // A signal (the process's own handlers run): return now as a timeout,
        // so that the caller checks its flags and peers, then retries.
        Err(ListenerWaitError::InterruptSignal) => Err(TransportError::Timeout),
        Err(e) => Err(service_error("waiting for an event", e)),
    }
}

impl LearnerEnd {
    /// Creates the run's services for `actors` actors, chunks of `chunk_len`
    /// f64s and weights of `weights_len` f32s, after removing what dead
    /// processes of this run left. Fails if the services exist (another
    /// learner of this run is alive).
    pub fn create(
        names: &ServiceNames,
        actors: usize,
        chunk_len: usize,
        weights_len: usize,
    ) -> Result<LearnerEnd, TransportError> {
        let node = node(names, "mlrl-learner")?;
        // NodeBuilder already cleans up dead nodes; this waits for a cleanup
        // another process may have begun.
        node.get()
            .blocking_cleanup_dead_nodes(Duration::from_millis(500));
        let nodes = actors + 2;
        let chunks = node
            .get()
            .service_builder(&service_name(&names.chunks())?)
            .publish_subscribe::<[f64]>()
            .user_header::<ChunkHeader>()
            .max_publishers(actors + 1)
            .max_subscribers(1)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(BUFFER)
            .subscriber_max_borrowed_samples(BORROWED)
            .history_size(0)
            .enable_safe_overflow(true)
            .create()
            .map_err(|e| service_error("creating the chunks service", e))?;
        let weights = node
            .get()
            .service_builder(&service_name(&names.weights())?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .max_publishers(1)
            .max_subscribers(actors + 1)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(BUFFER)
            .subscriber_max_borrowed_samples(BORROWED)
            .history_size(1)
            .enable_safe_overflow(true)
            .create()
            .map_err(|e| service_error("creating the weights service", e))?;
        let chunks_ready = node
            .get()
            .service_builder(&service_name(&names.chunks_ready())?)
            .event()
            .max_notifiers(actors + 1)
            .max_listeners(1)
            .max_nodes(nodes)
            .create()
            .map_err(|e| service_error("creating the chunks_ready event", e))?;
        let weights_ready = node
            .get()
            .service_builder(&service_name(&names.weights_ready())?)
            .event()
            .max_notifiers(1)
            .max_listeners(actors + 1)
            .max_nodes(nodes)
            .create()
            .map_err(|e| service_error("creating the weights_ready event", e))?;
        Ok(LearnerEnd {
            chunk_len,
            weights_len,
            pending: Vec::with_capacity(actors),
            stale: 0,
            published: false,
            chunk_subscriber: chunks
                .subscriber_builder()
                .buffer_size(BUFFER)
                .create()
                .map_err(|e| service_error("creating the chunk subscriber", e))?,
            weights_publisher: weights
                .publisher_builder()
                .initial_max_slice_len(weights_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .create()
                .map_err(|e| service_error("creating the weights publisher", e))?,
            chunks_listener: chunks_ready
                .listener_builder()
                .create()
                .map_err(|e| service_error("creating the chunks_ready listener", e))?,
            weights_notifier: weights_ready
                .notifier_builder()
                .default_event_id(WEIGHTS)
                .create()
                .map_err(|e| service_error("creating the weights_ready notifier", e))?,
            _chunks: chunks,
            _weights: weights,
            _chunks_ready: chunks_ready,
            _weights_ready: weights_ready,
            _node: node,
        })
    }

    /// Takes every chunk that arrived into `pending` (dropping stale ones).
    fn drain(&mut self, policy_version: u64) -> Result<(), TransportError> {
        while let Some(sample) = self
            .chunk_subscriber
            .receive()
            .map_err(|e| service_error("receiving a chunk", e))?
        {
            let header = *sample.user_header();
            check_chunk(&header, sample.payload().len(), self.chunk_len)?;
            if wanted(&header, policy_version)? {
                self.pending.push(sample);
            } else {
                self.stale += 1;
            }
        }
        Ok(())
    }

    /// Delivers the latest weights to actors that joined, and wakes them.
    fn welcome(&mut self) -> Result<(), TransportError> {
        self.weights_publisher
            .update_connections()
            .map_err(|e| service_error("connecting new actors", e))?;
        if self.published {
            self.weights_notifier
                .notify()
                .map_err(|e| service_error("waking the actors", e))?;
        }
        Ok(())
    }
}

impl ChunkSource for LearnerEnd {
    fn receive_chunks<R, F: FnOnce(&[(ChunkHeader, &[f64])]) -> R>(
        &mut self,
        want: usize,
        policy_version: u64,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError> {
        let deadline = Instant::now() + timeout;
        self.stale += drop_stale(&mut self.pending, |s| s.user_header(), policy_version)?;
        loop {
            self.drain(policy_version)?;
            if self.pending.len() >= want {
                let samples = std::mem::take(&mut self.pending);
                let chunks: Vec<(ChunkHeader, &[f64])> = samples
                    .iter()
                    .map(|s| (*s.user_header(), s.payload()))
                    .collect();
                return Ok(f(&chunks));
            }
            let mut hello = false;
            if !wait_until(&self.chunks_listener, deadline, |id| hello |= id == HELLO)? {
                return Err(TransportError::Timeout);
            }
            if hello {
                self.welcome()?;
            }
        }
    }

    fn stale_chunks(&self) -> u64 {
        self.stale
    }
}

impl WeightsSink for LearnerEnd {
    fn publish_weights(
        &mut self,
        header: WeightsHeader,
        weights: &[f32],
    ) -> Result<(), TransportError> {
        check_weights(&header, weights.len(), self.weights_len)?;
        let sample = self
            .weights_publisher
            .loan_slice_uninit(weights.len())
            .map_err(|e| service_error("loaning a weights sample", e))?;
        let mut sample = sample.write_from_slice(weights);
        *sample.user_header_mut() = header;
        sample
            .send()
            .map_err(|e| service_error("sending weights", e))?;
        self.published = true;
        self.weights_notifier
            .notify()
            .map_err(|e| service_error("waking the actors", e))?;
        Ok(())
    }
}

impl ActorEnd {
    /// Opens the run's services (the learner must have created them) as actor
    /// `actor`, publishing chunks of `chunk_len` f64s and expecting weights of
    /// `weights_len` f32s, and tells the learner it joined.
    pub fn open(
        names: &ServiceNames,
        actor: u32,
        chunk_len: usize,
        weights_len: usize,
    ) -> Result<ActorEnd, TransportError> {
        let node = node(names, &format!("mlrl-actor-{actor}"))?;
        let chunks = node
            .get()
            .service_builder(&service_name(&names.chunks())?)
            .publish_subscribe::<[f64]>()
            .user_header::<ChunkHeader>()
            .open()
            .map_err(|e| service_error("opening the chunks service", e))?;
        let weights = node
            .get()
            .service_builder(&service_name(&names.weights())?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .open()
            .map_err(|e| service_error("opening the weights service", e))?;
        let chunks_ready = node
            .get()
            .service_builder(&service_name(&names.chunks_ready())?)
            .event()
            .open()
            .map_err(|e| service_error("opening the chunks_ready event", e))?;
        let weights_ready = node
            .get()
            .service_builder(&service_name(&names.weights_ready())?)
            .event()
            .open()
            .map_err(|e| service_error("opening the weights_ready event", e))?;
        let end = ActorEnd {
            actor,
            chunk_len,
            weights_len,
            chunk_publisher: chunks
                .publisher_builder()
                .initial_max_slice_len(chunk_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .create()
                .map_err(|e| service_error("creating the chunk publisher", e))?,
            weights_subscriber: weights
                .subscriber_builder()
                .buffer_size(BUFFER)
                .history_request(1)
                .create()
                .map_err(|e| service_error("creating the weights subscriber", e))?,
            chunks_notifier: chunks_ready
                .notifier_builder()
                .default_event_id(CHUNK)
                .create()
                .map_err(|e| service_error("creating the chunks_ready notifier", e))?,
            weights_listener: weights_ready
                .listener_builder()
                .create()
                .map_err(|e| service_error("creating the weights_ready listener", e))?,
            _chunks: chunks,
            _weights: weights,
            _chunks_ready: chunks_ready,
            _weights_ready: weights_ready,
            _node: node,
        };
        end.chunks_notifier
            .notify_with_custom_event_id(HELLO)
            .map_err(|e| service_error("telling the learner", e))?;
        Ok(end)
    }

    /// This actor's index.
    pub fn actor(&self) -> u32 {
        self.actor
    }
}

impl ChunkSink for ActorEnd {
    fn publish_chunk<F: FnOnce(&mut ChunkHeader, &mut [f64])>(
        &mut self,
        fill: F,
    ) -> Result<(), TransportError> {
        let sample = self
            .chunk_publisher
            .loan_slice_uninit(self.chunk_len)
            .map_err(|e| service_error("loaning a chunk sample", e))?;
        // Initialised once (NaN, so a region `fill` forgets shows), then
        // written in place: the payload never exists outside shared memory.
        let mut sample = sample.write_from_fn(|_| f64::NAN);
        let mut header = ChunkHeader::default();
        fill(&mut header, sample.payload_mut());
        check_filled_chunk(&header, self.actor, self.chunk_len)?;
        *sample.user_header_mut() = header;
        sample
            .send()
            .map_err(|e| service_error("sending a chunk", e))?;
        self.chunks_notifier
            .notify()
            .map_err(|e| service_error("waking the learner", e))?;
        Ok(())
    }
}

impl WeightsSource for ActorEnd {
    fn wait_weights<R, F: FnOnce(&WeightsHeader, &[f32]) -> R>(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            // The latest that arrived; older ones are released at once.
            let mut latest = None;
            while let Some(sample) = self
                .weights_subscriber
                .receive()
                .map_err(|e| service_error("receiving weights", e))?
            {
                latest = Some(sample);
            }
            if let Some(sample) = latest {
                let header = *sample.user_header();
                if answers(&header, newer_than) {
                    check_weights(&header, sample.payload().len(), self.weights_len)?;
                    return Ok(f(&header, sample.payload()));
                }
            }
            if !wait_until(&self.weights_listener, deadline, |_| ())? {
                return Err(TransportError::Timeout);
            }
        }
    }
}
