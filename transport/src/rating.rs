//! The rating services of a run: the learner publishes rating queries and
//! acknowledgements and receives ratings ([`QueryEnd`]); any number of rater
//! processes up to [`MAX_RATERS`] attach, detach and attach again
//! ([`RaterEnd`]). Messages and the exactly-once rule are in
//! `mlrl_shared::rating_wire`.
//!
//! No events here: raters poll (their work is paced by people or by the
//! learner's rounds, not by microseconds), and the learner polls between its
//! iterations or while it waits for a round. Every queue has safe overflow,
//! so a slow or absent rater never blocks the learner; what overflows is
//! sent again (the learner republishes unrated queries, raters resend
//! unacknowledged ratings).

use crate::ipc::{node, service_error, service_name, RunNode, Svc};
use crate::{ServiceNames, TransportError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe;
use mlrl_shared::rating_wire::{AckMsg, QueryHeader, RatingMsg, RATING_WIRE_VERSION};

/// Rater processes that may be attached at once.
pub const MAX_RATERS: usize = 16;
/// Queries a rater's queue holds (a round is at most a few hundred).
const QUERY_BUFFER: usize = 1024;
/// Ratings the learner's queue holds between two polls.
const RATING_BUFFER: usize = 4096;
const ACK_BUFFER: usize = 256;

type QueryPort = publish_subscribe::PortFactory<Svc, [f64], QueryHeader>;

/// The learner's end of the rating services.
pub struct QueryEnd {
    queries: Publisher<Svc, [f64], QueryHeader>,
    queries_sim: Publisher<Svc, [f64], QueryHeader>,
    ratings: Subscriber<Svc, RatingMsg, ()>,
    acks: Publisher<Svc, AckMsg, ()>,
    _services: (QueryPort, QueryPort),
    _ratings: publish_subscribe::PortFactory<Svc, RatingMsg, ()>,
    _acks: publish_subscribe::PortFactory<Svc, AckMsg, ()>,
    _node: RunNode,
}

/// A rater's end: queries in (with or without rewards), ratings out, acks in.
pub struct RaterEnd {
    queries: Subscriber<Svc, [f64], QueryHeader>,
    ratings: Publisher<Svc, RatingMsg, ()>,
    acks: Subscriber<Svc, AckMsg, ()>,
    _queries: QueryPort,
    _ratings: publish_subscribe::PortFactory<Svc, RatingMsg, ()>,
    _acks: publish_subscribe::PortFactory<Svc, AckMsg, ()>,
    _node: RunNode,
}

impl QueryEnd {
    /// Creates the run's rating services (`query_len`: the f64s of one
    /// query's payload).
    pub fn create(names: &ServiceNames, query_len: usize) -> Result<QueryEnd, TransportError> {
        let node = node(names, "mlrl-learner-ratings")?;
        let nodes = MAX_RATERS + 1;
        let query_service = |name: String, what: &str| {
            node.get()
                .service_builder(&service_name(&name)?)
                .publish_subscribe::<[f64]>()
                .user_header::<QueryHeader>()
                .max_publishers(1)
                .max_subscribers(MAX_RATERS)
                .max_nodes(nodes)
                .subscriber_max_buffer_size(QUERY_BUFFER)
                .history_size(0)
                .enable_safe_overflow(true)
                .create()
                .map_err(|e| service_error(&format!("creating the {what} service"), e))
        };
        let q = query_service(names.queries(), "queries")?;
        let qs = query_service(names.queries_sim(), "queries_sim")?;
        let ratings = node
            .get()
            .service_builder(&service_name(&names.ratings())?)
            .publish_subscribe::<RatingMsg>()
            .max_publishers(MAX_RATERS)
            .max_subscribers(1)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(RATING_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .create()
            .map_err(|e| service_error("creating the ratings service", e))?;
        let acks = node
            .get()
            .service_builder(&service_name(&names.acks())?)
            .publish_subscribe::<AckMsg>()
            .max_publishers(1)
            .max_subscribers(MAX_RATERS)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(ACK_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .create()
            .map_err(|e| service_error("creating the acks service", e))?;
        let publisher = |p: &QueryPort, what: &str| {
            p.publisher_builder()
                .initial_max_slice_len(query_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(2)
                .create()
                .map_err(|e| service_error(&format!("creating the {what} publisher"), e))
        };
        Ok(QueryEnd {
            queries: publisher(&q, "queries")?,
            queries_sim: publisher(&qs, "queries_sim")?,
            ratings: ratings
                .subscriber_builder()
                .buffer_size(RATING_BUFFER)
                .create()
                .map_err(|e| service_error("creating the ratings subscriber", e))?,
            acks: acks
                .publisher_builder()
                .create()
                .map_err(|e| service_error("creating the acks publisher", e))?,
            _services: (q, qs),
            _ratings: ratings,
            _acks: acks,
            _node: node,
        })
    }

    /// Publishes one query: `states_actions` (T×S then T×A) on both
    /// services, the true `rewards` (T) only on the simulated raters'.
    pub fn publish_query(
        &mut self,
        header: &QueryHeader,
        states_actions: &[f64],
        rewards: &[f64],
    ) -> Result<(), TransportError> {
        let t = header.steps as usize;
        let sa = t * (header.state_dim as usize + header.action_dim as usize);
        if states_actions.len() != sa || rewards.len() != t {
            return Err(TransportError::Invalid(format!(
                "query {}: {} state/action values and {} rewards, its header says {sa} and {t}",
                header.id(),
                states_actions.len(),
                rewards.len()
            )));
        }
        self.queries
            .update_connections()
            .map_err(|e| service_error("connecting raters", e))?;
        self.queries_sim
            .update_connections()
            .map_err(|e| service_error("connecting raters", e))?;
        for (publisher, with_rewards) in [(&self.queries, false), (&self.queries_sim, true)] {
            let mut h = *header;
            h.version = RATING_WIRE_VERSION;
            h.has_rewards = with_rewards as u32;
            let sample = publisher
                .loan_slice_uninit(sa + t)
                .map_err(|e| service_error("loaning a query", e))?;
            let mut sample = sample.write_from_fn(|i| {
                if i < sa {
                    states_actions[i]
                } else if with_rewards {
                    rewards[i - sa]
                } else {
                    0.0
                }
            });
            *sample.user_header_mut() = h;
            sample
                .send()
                .map_err(|e| service_error("sending a query", e))?;
        }
        Ok(())
    }

    /// Every rating that arrived since the last call.
    pub fn receive_ratings(&mut self) -> Result<Vec<RatingMsg>, TransportError> {
        let mut out = Vec::new();
        while let Some(sample) = self
            .ratings
            .receive()
            .map_err(|e| service_error("receiving a rating", e))?
        {
            out.push(*sample.payload());
        }
        Ok(out)
    }

    pub fn publish_ack(&mut self, ack: &AckMsg) -> Result<(), TransportError> {
        self.acks
            .update_connections()
            .map_err(|e| service_error("connecting raters", e))?;
        self.acks
            .send_copy(*ack)
            .map_err(|e| service_error("sending an ack", e))?;
        Ok(())
    }
}

impl RaterEnd {
    /// Attaches to the run's rating services; `with_rewards` takes the
    /// simulated raters' queries (true rewards included). An error when no
    /// training of that run is live.
    pub fn open(
        names: &ServiceNames,
        with_rewards: bool,
        who: &str,
    ) -> Result<RaterEnd, TransportError> {
        let node = node(names, who)?;
        let queries_name = if with_rewards {
            names.queries_sim()
        } else {
            names.queries()
        };
        let queries = node
            .get()
            .service_builder(&service_name(&queries_name)?)
            .publish_subscribe::<[f64]>()
            .user_header::<QueryHeader>()
            .open()
            .map_err(|e| {
                service_error("opening the queries service (is the training running?)", e)
            })?;
        let ratings = node
            .get()
            .service_builder(&service_name(&names.ratings())?)
            .publish_subscribe::<RatingMsg>()
            .open()
            .map_err(|e| service_error("opening the ratings service", e))?;
        let acks = node
            .get()
            .service_builder(&service_name(&names.acks())?)
            .publish_subscribe::<AckMsg>()
            .open()
            .map_err(|e| service_error("opening the acks service", e))?;
        Ok(RaterEnd {
            queries: queries
                .subscriber_builder()
                .buffer_size(QUERY_BUFFER)
                .create()
                .map_err(|e| service_error("creating the queries subscriber", e))?,
            ratings: ratings
                .publisher_builder()
                .create()
                .map_err(|e| service_error("creating the ratings publisher", e))?,
            acks: acks
                .subscriber_builder()
                .buffer_size(ACK_BUFFER)
                .create()
                .map_err(|e| service_error("creating the acks subscriber", e))?,
            _queries: queries,
            _ratings: ratings,
            _acks: acks,
            _node: node,
        })
    }

    /// Hands every query that arrived since the last call to `f`, in place.
    pub fn receive_queries(
        &mut self,
        mut f: impl FnMut(&QueryHeader, &[f64]),
    ) -> Result<usize, TransportError> {
        let mut n = 0;
        while let Some(sample) = self
            .queries
            .receive()
            .map_err(|e| service_error("receiving a query", e))?
        {
            let h = sample.user_header();
            if h.version != RATING_WIRE_VERSION || sample.payload().len() != h.payload_len() {
                return Err(TransportError::Invalid(format!(
                    "query {} of wire version {} with {} values, expected version {} and {}",
                    h.id(),
                    h.version,
                    sample.payload().len(),
                    RATING_WIRE_VERSION,
                    h.payload_len()
                )));
            }
            f(h, sample.payload());
            n += 1;
        }
        Ok(n)
    }

    pub fn publish_rating(&mut self, rating: &RatingMsg) -> Result<(), TransportError> {
        self.ratings
            .update_connections()
            .map_err(|e| service_error("connecting to the learner", e))?;
        self.ratings
            .send_copy(*rating)
            .map_err(|e| service_error("sending a rating", e))?;
        Ok(())
    }

    /// Every acknowledgement that arrived since the last call.
    pub fn receive_acks(&mut self) -> Result<Vec<AckMsg>, TransportError> {
        let mut out = Vec::new();
        while let Some(sample) = self
            .acks
            .receive()
            .map_err(|e| service_error("receiving an ack", e))?
        {
            out.push(*sample.payload());
        }
        Ok(out)
    }
}
