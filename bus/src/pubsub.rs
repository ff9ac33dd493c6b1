//! Typed publishers and subscribers.
//!
//! Subscribers never block Zenoh: samples go from Zenoh's callback into a bounded queue (or a
//! latest-value slot), and a full queue drops the sample and counts it. Decoding happens in
//! [`Subscriber::recv`], on the caller's task; a sample that does not decode is counted,
//! logged and skipped.

use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use taco_proto::{Qos, WireMessage, now_ns};
use tokio::sync::{mpsc, watch};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

use crate::{Bus, BusError, Result, zenoh_err};

/// Zenoh QoS for a proto QoS class (DESIGN.md §4 "QoS").
pub(crate) fn zenoh_qos(qos: Qos) -> (Priority, CongestionControl, bool) {
    match qos {
        Qos::Control => (Priority::RealTime, CongestionControl::Drop, true),
        Qos::State => (Priority::InteractiveHigh, CongestionControl::Drop, true),
        Qos::Stream => (Priority::DataHigh, CongestionControl::Drop, false),
        Qos::Status => (Priority::DataLow, CongestionControl::Drop, false),
        Qos::Reliable => (Priority::Data, CongestionControl::Block, false),
    }
}

/// Publishes messages of one type on one key, with the type's QoS.
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    key: String,
    _m: PhantomData<fn(M)>,
}

impl<M> std::fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher").field("key", &self.key).finish()
    }
}

impl<M: WireMessage> Publisher<M> {
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Encodes and puts `msg`. An invalid message (e.g. a NaN pose) is refused here, before it
    /// reaches the wire.
    pub async fn put(&self, msg: &M) -> Result<()> {
        let bytes = msg.encode()?;
        self.inner
            .put(bytes)
            .await
            .map_err(|e| zenoh_err("put", &self.key, e))
    }

    /// [`Publisher::put`] for code that cannot await: a Zenoh callback, a plain thread. Zenoh
    /// does the put synchronously (it does not block on the network with this QoS's
    /// congestion control `Drop`; with `Block` it may wait for room).
    pub fn put_now(&self, msg: &M) -> Result<()> {
        self.put_encoded_now(msg.encode()?)
    }

    /// [`Publisher::put_encoded`] for code that cannot await.
    pub fn put_encoded_now(&self, bytes: Vec<u8>) -> Result<()> {
        use zenoh::Wait as _;
        self.inner
            .put(bytes)
            .wait()
            .map_err(|e| zenoh_err("put", &self.key, e))
    }

    /// Waits until at least one subscriber matches this publisher, or `timeout` passes.
    /// Returns whether one matched. Lets a producer avoid publishing into the void at start-up.
    pub async fn wait_for_subscribers(&self, timeout: std::time::Duration) -> Result<bool> {
        let listener = self
            .inner
            .matching_listener()
            .await
            .map_err(|e| zenoh_err("matching listener", &self.key, e))?;
        let status = self
            .inner
            .matching_status()
            .await
            .map_err(|e| zenoh_err("matching status", &self.key, e))?;
        let matched = status.matching() || {
            let wait = async {
                while let Ok(s) = listener.recv_async().await {
                    if s.matching() {
                        return true;
                    }
                }
                false
            };
            tokio::time::timeout(timeout, wait).await.unwrap_or(false)
        };
        // Undeclare explicitly: a dropped listener still gets the next status change and
        // Zenoh logs an error about its closed channel.
        listener
            .undeclare()
            .await
            .map_err(|e| zenoh_err("matching listener", &self.key, e))?;
        Ok(matched)
    }

    /// Puts bytes that are already an encoded `M` (e.g. replayed from a file), unchecked.
    pub async fn put_encoded(&self, bytes: Vec<u8>) -> Result<()> {
        self.inner
            .put(bytes)
            .await
            .map_err(|e| zenoh_err("put", &self.key, e))
    }
}

/// Publishes encoded messages of one encoding on one key (see [`Bus::raw_publisher`]).
pub struct RawPublisher {
    inner: zenoh::pubsub::Publisher<'static>,
    key: String,
}

impl std::fmt::Debug for RawPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawPublisher")
            .field("key", &self.key)
            .finish()
    }
}

impl RawPublisher {
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Puts bytes the caller encoded (with the encoding the publisher was declared with).
    pub async fn put(&self, bytes: Vec<u8>) -> Result<()> {
        self.inner
            .put(bytes)
            .await
            .map_err(|e| zenoh_err("put", &self.key, e))
    }
}

/// How a subscriber queues samples until they are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Every sample, in order, up to this many waiting; beyond that new samples are dropped
    /// and counted.
    Queue(usize),
    /// Only the newest sample (camera previews, status displays).
    Latest,
}

/// Counters of one subscription.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriberStats {
    /// Samples that arrived from Zenoh.
    pub received: u64,
    /// Samples dropped because the queue was full (never in `Latest` mode: there the
    /// newest replaces the old, which is the point).
    pub overflowed: u64,
    /// Samples skipped because they did not decode.
    pub malformed: u64,
}

#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    overflowed: AtomicU64,
    malformed: AtomicU64,
}

/// A sample as it came off the wire, with the time it arrived.
#[derive(Debug, Clone)]
pub struct RawSample {
    pub key: String,
    pub encoding: String,
    pub payload: ZBytes,
    /// When the sample reached this process, by the process clock ([`taco_proto::now_ns`]:
    /// Unix ns that never go backwards).
    pub received_ns: u64,
}

impl RawSample {
    fn from_sample(sample: &Sample) -> Self {
        Self {
            key: sample.key_expr().to_string(),
            encoding: sample.encoding().to_string(),
            payload: sample.payload().clone(),
            received_ns: now_ns(),
        }
    }
}

/// A decoded message with where and when it arrived. `raw` keeps the wire bytes, which the
/// collector writes verbatim.
#[derive(Debug, Clone)]
pub struct Received<M> {
    pub msg: M,
    pub raw: RawSample,
}

enum Inbox {
    Queue(mpsc::Receiver<RawSample>),
    Latest(watch::Receiver<Option<RawSample>>),
}

/// Undecoded samples of any type on a key expression (e.g. `taco/r1/**` for the collector).
pub struct RawSubscriber {
    _sub: zenoh::pubsub::Subscriber<()>,
    inbox: Inbox,
    counters: Arc<Counters>,
    key: String,
}

impl std::fmt::Debug for RawSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawSubscriber")
            .field("key", &self.key)
            .finish()
    }
}

impl RawSubscriber {
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The next sample; `Err(Closed)` once the session is gone.
    pub async fn recv(&mut self) -> Result<RawSample> {
        match &mut self.inbox {
            Inbox::Queue(rx) => rx
                .recv()
                .await
                .ok_or_else(|| BusError::Closed(self.key.clone())),
            Inbox::Latest(rx) => loop {
                rx.changed()
                    .await
                    .map_err(|_| BusError::Closed(self.key.clone()))?;
                if let Some(s) = rx.borrow_and_update().clone() {
                    return Ok(s);
                }
            },
        }
    }

    /// The next sample if one is waiting, without waiting.
    pub fn try_recv(&mut self) -> Option<RawSample> {
        match &mut self.inbox {
            Inbox::Queue(rx) => rx.try_recv().ok(),
            Inbox::Latest(rx) => {
                if rx.has_changed().unwrap_or(false) {
                    rx.borrow_and_update().clone()
                } else {
                    None
                }
            }
        }
    }

    pub fn stats(&self) -> SubscriberStats {
        SubscriberStats {
            received: self.counters.received.load(Ordering::Relaxed),
            overflowed: self.counters.overflowed.load(Ordering::Relaxed),
            malformed: self.counters.malformed.load(Ordering::Relaxed),
        }
    }
}

/// Decoded messages of one type on a key expression.
pub struct Subscriber<M> {
    raw: RawSubscriber,
    _m: PhantomData<fn() -> M>,
}

impl<M> std::fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriber")
            .field("key", &self.raw.key)
            .finish()
    }
}

impl<M: WireMessage> Subscriber<M> {
    pub fn key(&self) -> &str {
        &self.raw.key
    }

    /// The next message that decodes; malformed samples are counted and skipped.
    pub async fn recv(&mut self) -> Result<Received<M>> {
        loop {
            let raw = self.raw.recv().await?;
            if let Some(r) = self.decode(raw) {
                return Ok(r);
            }
        }
    }

    /// The next message that decodes, if one is waiting.
    pub fn try_recv(&mut self) -> Option<Received<M>> {
        while let Some(raw) = self.raw.try_recv() {
            if let Some(r) = self.decode(raw) {
                return Some(r);
            }
        }
        None
    }

    fn decode(&self, raw: RawSample) -> Option<Received<M>> {
        let bytes = raw.payload.to_bytes();
        match taco_proto::decode::<M>(&raw.encoding, &bytes) {
            Ok(msg) => Some(Received { msg, raw }),
            Err(error) => {
                let n = self.raw.counters.malformed.fetch_add(1, Ordering::Relaxed) + 1;
                // The first few, then one in a thousand: a flood of garbage must not flood logs.
                if n <= 10 || n.is_multiple_of(1000) {
                    tracing::warn!(key = %raw.key, malformed_total = n, %error, "bus: skipped a malformed sample");
                }
                None
            }
        }
    }

    pub fn stats(&self) -> SubscriberStats {
        self.raw.stats()
    }
}

impl Bus {
    /// Declares a publisher for `M` on `key`, with `M`'s encoding and QoS.
    pub async fn publisher<M: WireMessage>(&self, key: &str) -> Result<Publisher<M>> {
        let (priority, congestion, express) = zenoh_qos(M::QOS);
        let inner = self
            .session
            .declare_publisher(key.to_owned())
            .encoding(Encoding::from(M::ENCODING))
            .priority(priority)
            .congestion_control(congestion)
            .express(express)
            .await
            .map_err(|e| zenoh_err("declare publisher", key, e))?;
        Ok(Publisher {
            inner,
            key: key.to_owned(),
            _m: PhantomData,
        })
    }

    /// Declares a publisher of already-encoded messages with `encoding` and the QoS of
    /// class `qos` (for code that publishes messages of a type it learns at run time).
    pub async fn raw_publisher(&self, key: &str, encoding: &str, qos: Qos) -> Result<RawPublisher> {
        let (priority, congestion, express) = zenoh_qos(qos);
        let inner = self
            .session
            .declare_publisher(key.to_owned())
            .encoding(Encoding::from(encoding.to_owned()))
            .priority(priority)
            .congestion_control(congestion)
            .express(express)
            .await
            .map_err(|e| zenoh_err("declare publisher", key, e))?;
        Ok(RawPublisher {
            inner,
            key: key.to_owned(),
        })
    }

    /// Puts one message without declaring a publisher (events, rare messages).
    pub async fn put<M: WireMessage>(&self, key: &str, msg: &M) -> Result<()> {
        let (priority, congestion, express) = zenoh_qos(M::QOS);
        self.session
            .put(key.to_owned(), msg.encode()?)
            .encoding(Encoding::from(M::ENCODING))
            .priority(priority)
            .congestion_control(congestion)
            .express(express)
            .await
            .map_err(|e| zenoh_err("put", key, e))
    }

    /// Subscribes to samples of any type on `key`, undecoded.
    pub async fn raw_subscriber(&self, key: &str, delivery: Delivery) -> Result<RawSubscriber> {
        let counters = Arc::new(Counters::default());
        let c = counters.clone();
        let (inbox, callback): (Inbox, Box<dyn Fn(Sample) + Send + Sync>) = match delivery {
            Delivery::Queue(capacity) => {
                let (tx, rx) = mpsc::channel(capacity.max(1));
                let cb = move |sample: Sample| {
                    c.received.fetch_add(1, Ordering::Relaxed);
                    if tx.try_send(RawSample::from_sample(&sample)).is_err() {
                        c.overflowed.fetch_add(1, Ordering::Relaxed);
                    }
                };
                (Inbox::Queue(rx), Box::new(cb))
            }
            Delivery::Latest => {
                let (tx, rx) = watch::channel(None);
                let cb = move |sample: Sample| {
                    c.received.fetch_add(1, Ordering::Relaxed);
                    tx.send_replace(Some(RawSample::from_sample(&sample)));
                };
                (Inbox::Latest(rx), Box::new(cb))
            }
        };
        let sub = self
            .session
            .declare_subscriber(key.to_owned())
            .callback(callback)
            .await
            .map_err(|e| zenoh_err("declare subscriber", key, e))?;
        Ok(RawSubscriber {
            _sub: sub,
            inbox,
            counters,
            key: key.to_owned(),
        })
    }

    /// Subscribes to messages of type `M` on `key`.
    pub async fn subscriber<M: WireMessage>(
        &self,
        key: &str,
        delivery: Delivery,
    ) -> Result<Subscriber<M>> {
        Ok(Subscriber {
            raw: self.raw_subscriber(key, delivery).await?,
            _m: PhantomData,
        })
    }
}
