//! Typed queries and queryables.
//!
//! A queryable answers with `Rep` or with an [`ErrorReply`]; a request whose payload does not
//! decode gets an `ErrorReply { code: BadRequest }` automatically and never reaches the
//! service. On the asking side every `get` has a timeout.

use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use taco_proto::{DecodeError, ErrorCode, ErrorReply, WireMessage};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{ConsolidationMode, QueryTarget};

use crate::{Bus, BusError, Result, zenoh_err};

/// Why one reply of a `get` is not a `Rep`.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error("the service answered {:?}: {}", .0.code, .0.message)]
    Remote(ErrorReply),
    #[error("the reply did not decode: {0}")]
    Decode(#[from] DecodeError),
}

/// One query to a typed queryable, with its decoded payload.
#[derive(Debug)]
pub struct Request<Req> {
    query: zenoh::query::Query,
    /// The decoded payload; `None` when the query carried none.
    pub payload: Option<Req>,
}

impl<Req> Request<Req> {
    /// The selector's parameters (`key?a=1;b=2` → `a`, `b`).
    pub fn parameter(&self, name: &str) -> Option<String> {
        self.query
            .selector()
            .parameters()
            .get(name)
            .map(str::to_owned)
    }

    pub fn key(&self) -> String {
        self.query.key_expr().to_string()
    }

    /// Answers with `rep`.
    pub async fn reply<Rep: WireMessage>(self, rep: &Rep) -> Result<()> {
        let bytes = match rep.encode() {
            Ok(b) => b,
            Err(e) => {
                // The service built a reply it may not send; tell the asker instead of hanging.
                let msg = format!("the service produced an invalid reply: {e}");
                self.reply_err(ErrorCode::Internal, &msg).await?;
                return Err(e.into());
            }
        };
        let key = self.query.key_expr().clone();
        self.query
            .reply(key.clone(), bytes)
            .encoding(Encoding::from(Rep::ENCODING))
            .await
            .map_err(|e| zenoh_err("reply", key.as_str(), e))
    }

    /// Answers with raw bytes in `encoding` (e.g. a byte range of a file).
    pub async fn reply_bytes(self, encoding: &str, bytes: Vec<u8>) -> Result<()> {
        let key = self.query.key_expr().clone();
        self.query
            .reply(key.clone(), bytes)
            .encoding(Encoding::from(encoding.to_owned()))
            .await
            .map_err(|e| zenoh_err("reply", key.as_str(), e))
    }

    /// Answers with an error.
    pub async fn reply_err(self, code: ErrorCode, message: &str) -> Result<()> {
        reply_error(&self.query, code, message).await
    }
}

/// An `ErrorReply`'s bytes, the message cut to at most 8 KiB at a character boundary (it may
/// quote the asker's own text: `String::truncate` inside a character would panic).
fn error_bytes(code: ErrorCode, message: &str) -> Result<Vec<u8>> {
    let mut end = message.len().min(8 * 1024);
    while !message.is_char_boundary(end) {
        end -= 1;
    }
    let message = message[..end].to_owned();
    Ok(ErrorReply { code, message }.encode()?)
}

async fn reply_error(query: &zenoh::query::Query, code: ErrorCode, message: &str) -> Result<()> {
    query
        .reply_err(error_bytes(code, message)?)
        .encoding(Encoding::from(ErrorReply::ENCODING))
        .await
        .map_err(|e| zenoh_err("reply_err", query.key_expr().as_str(), e))
}

/// The error a queryable replied with (an `ErrorReply`, or why it is not one).
fn remote_error(err: &zenoh::query::ReplyError) -> QueryError {
    let enc = err.encoding().to_string();
    match taco_proto::decode::<ErrorReply>(&enc, &err.payload().to_bytes()) {
        Ok(e) => QueryError::Remote(e),
        Err(d) => QueryError::Decode(d),
    }
}

/// A typed queryable: yields requests whose payload decoded as `Req`.
pub struct Queryable<Req> {
    inner: zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>,
    key: String,
    malformed: Arc<AtomicU64>,
    _m: PhantomData<fn() -> Req>,
}

impl<Req> std::fmt::Debug for Queryable<Req> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Queryable").field("key", &self.key).finish()
    }
}

impl<Req: WireMessage> Queryable<Req> {
    /// The next well-formed request. Malformed ones are answered with `BadRequest` here.
    pub async fn recv(&self) -> Result<Request<Req>> {
        loop {
            let query = self
                .inner
                .recv_async()
                .await
                .map_err(|_| BusError::Closed(self.key.clone()))?;
            let decoded = match (query.payload(), query.encoding()) {
                (None, _) => Ok(None),
                (Some(p), enc) => {
                    let enc = enc.map(ToString::to_string).unwrap_or_default();
                    taco_proto::decode::<Req>(&enc, &p.to_bytes()).map(Some)
                }
            };
            match decoded {
                Ok(payload) => return Ok(Request { query, payload }),
                Err(e) => {
                    let n = self.malformed.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::warn!(key = %self.key, malformed_total = n, error = %e, "bus: refused a malformed request");
                    if let Err(reply_err) =
                        reply_error(&query, ErrorCode::BadRequest, &e.to_string()).await
                    {
                        tracing::warn!(key = %self.key, error = %reply_err, "bus: could not send the error reply");
                    }
                }
            }
        }
    }

    /// Requests refused because their payload did not decode.
    pub fn malformed(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }
}

impl Bus {
    /// Declares a queryable on `key` whose requests carry `Req` (or nothing).
    pub async fn queryable<Req: WireMessage>(&self, key: &str) -> Result<Queryable<Req>> {
        let inner = self
            .session
            .declare_queryable(key.to_owned())
            .await
            .map_err(|e| zenoh_err("declare queryable", key, e))?;
        Ok(Queryable {
            inner,
            key: key.to_owned(),
            malformed: Arc::default(),
            _m: PhantomData,
        })
    }

    /// Sends a query (with `req` as payload, if any) and collects every reply until `timeout`.
    pub async fn get<Req: WireMessage, Rep: WireMessage>(
        &self,
        key: &str,
        req: Option<&Req>,
        timeout: Duration,
    ) -> Result<Vec<Result<Rep, QueryError>>> {
        let replies = self.send_get(key, req, timeout).await?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            out.push(match reply.result() {
                Ok(sample) => {
                    let enc = sample.encoding().to_string();
                    taco_proto::decode::<Rep>(&enc, &sample.payload().to_bytes())
                        .map_err(QueryError::from)
                }
                Err(err) => Err(remote_error(err)),
            });
        }
        Ok(out)
    }

    /// Sends a query and returns the first reply, or `NoReply` if none came within `timeout`.
    pub async fn get_one<Req: WireMessage, Rep: WireMessage>(
        &self,
        key: &str,
        req: Option<&Req>,
        timeout: Duration,
    ) -> Result<Result<Rep, QueryError>> {
        let started = std::time::Instant::now();
        self.get::<Req, Rep>(key, req, timeout)
            .await?
            .into_iter()
            .next()
            .ok_or_else(|| BusError::NoReply {
                key: key.to_owned(),
                timeout,
                after: started.elapsed(),
            })
    }

    /// Sends a query (with `req` as payload, if any) whose answer is raw bytes (a
    /// [`Request::reply_bytes`]), and returns the first reply's bytes.
    pub async fn get_bytes<Req: WireMessage>(
        &self,
        key: &str,
        req: Option<&Req>,
        timeout: Duration,
    ) -> Result<std::result::Result<Vec<u8>, QueryError>> {
        let started = std::time::Instant::now();
        let replies = self.send_get(key, req, timeout).await?;
        let reply = replies.recv_async().await.map_err(|_| BusError::NoReply {
            key: key.to_owned(),
            timeout,
            after: started.elapsed(),
        })?;
        Ok(match reply.result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(err) => Err(remote_error(err)),
        })
    }

    /// Sends a query to every queryable on `key`, with `req` as payload if any.
    async fn send_get<Req: WireMessage>(
        &self,
        key: &str,
        req: Option<&Req>,
        timeout: Duration,
    ) -> Result<FifoChannelHandler<zenoh::query::Reply>> {
        let mut get = self
            .session
            .get(key.to_owned())
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout);
        if let Some(req) = req {
            get = get
                .payload(req.encode()?)
                .encoding(Encoding::from(Req::ENCODING));
        }
        get.await.map_err(|e| zenoh_err("get", key, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_error_message_is_cut_at_a_character_boundary() {
        // 8191 ASCII bytes, then a 3-byte character across the 8 KiB mark.
        let message = format!("{}€ and more", "a".repeat(8 * 1024 - 1));
        let bytes = error_bytes(ErrorCode::BadRequest, &message).expect("encodes");
        let reply = ErrorReply::decode(&bytes).expect("decodes");
        assert_eq!(reply.message, "a".repeat(8 * 1024 - 1));
        let short = error_bytes(ErrorCode::BadRequest, "short").expect("encodes");
        assert_eq!(
            ErrorReply::decode(&short).expect("decodes").message,
            "short"
        );
    }
}
