//! One headset's WebSocket: the handshake's checks (token, origin, robot), then the session —
//! hello and ownership, pings for the clock, samples validated by [`Link`] and published as
//! `VrControllerState`, the HUD's status five times a second, and the end (close, takeover or
//! silence), after which nothing more is published and teleop's staleness rule disengages.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::http::{HeaderMap, header};
use axum::response::Response;
use taco_bus::{Bus, Publisher};
use taco_proto::{VrControllerState, now_ns};

use super::hub::{Grant, XrHub};
use super::link::{Counters, Link, MAX_RATE_HZ};
use super::wire::{
    self, ClientMsg, Hello, InterventionHud, MAX_SOCKET_MESSAGE_BYTES, Refusal, Refused, ServerMsg,
    TeleopHud,
};
use crate::live::Live;

/// Close codes (the 4000–4999 range is the application's).
pub const CLOSE_BUSY: u16 = 4409;
pub const CLOSE_TAKEN_OVER: u16 = 4408;
pub const CLOSE_NO_HELLO: u16 = 4400;
pub const CLOSE_SILENT: u16 = 4410;

const PING_PERIOD: Duration = Duration::from_millis(500);
const STATUS_PERIOD: Duration = Duration::from_millis(200);
const HELLO_TIMEOUT: Duration = Duration::from_secs(10);
/// A session that sends nothing (not even pongs) this long is closed: a headset asleep or
/// gone must not keep the robot from everyone else.
const SILENT_CLOSE_NS: u64 = 5_000_000_000;
/// Refusals echoed to the page per second, at most (a flood is counted, not echoed).
const REFUSALS_ECHOED_PER_S: u32 = 5;

/// What a session needs from the dashboard.
#[derive(Debug, Clone)]
pub struct SessionDeps {
    pub bus: Bus,
    pub hub: Arc<XrHub>,
    pub live: Arc<Live>,
}

/// The handshake's checks: `Origin` (when sent) names this server's own host.
pub fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok()) else {
        // Not a browser: a tool with the token.
        return true;
    };
    let Some(host) = headers.get(header::HOST).and_then(|v| v.to_str().ok()) else {
        return false;
    };
    let authority = origin
        .strip_prefix("https://")
        .or_else(|| origin.strip_prefix("http://"))
        .unwrap_or("");
    authority.eq_ignore_ascii_case(host)
}

/// Upgrades to the session for `robot` (its id already checked).
pub fn upgrade(ws: WebSocketUpgrade, robot: String, deps: SessionDeps) -> Response {
    ws.max_message_size(MAX_SOCKET_MESSAGE_BYTES)
        .max_frame_size(MAX_SOCKET_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let mut s = Session {
                socket,
                robot,
                deps,
                echoed: (0, 0),
            };
            if let Err(e) = s.run().await {
                tracing::debug!(robot = s.robot, error = %e, "xr socket ended");
            }
        })
}

/// What became of one message.
enum Taken {
    Done,
    Refused(Refused),
    /// The page said bye: nothing more is taken from it.
    Bye,
}

struct Session {
    socket: WebSocket,
    robot: String,
    deps: SessionDeps,
    /// (second, refusals echoed in it).
    echoed: (u64, u32),
}

impl Session {
    async fn send(&mut self, m: &ServerMsg) -> Result<(), axum::Error> {
        self.socket.send(Message::Text(m.to_json().into())).await
    }

    async fn close(&mut self, code: u16, reason: &str) {
        let _ = self
            .socket
            .send(Message::Close(Some(CloseFrame {
                code,
                reason: reason.into(),
            })))
            .await;
    }

    /// Tells the page why a message was refused, unless it has been told enough this second.
    async fn tell(&mut self, r: Refused) -> Result<(), axum::Error> {
        let second = now_ns() / 1_000_000_000;
        if self.echoed.0 != second {
            self.echoed = (second, 0);
        }
        if self.echoed.1 >= REFUSALS_ECHOED_PER_S {
            return Ok(());
        }
        self.echoed.1 += 1;
        self.send(&ServerMsg::Refused {
            reason: r.reason,
            detail: r.detail,
        })
        .await
    }

    /// Waits for the page's hello; what comes before it is refused and counted.
    async fn hello(&mut self, early: &mut Counters) -> Result<Option<Hello>, axum::Error> {
        let deadline = tokio::time::Instant::now() + HELLO_TIMEOUT;
        loop {
            let msg = match tokio::time::timeout_at(deadline, self.socket.recv()).await {
                Err(_) => {
                    self.close(CLOSE_NO_HELLO, "no hello").await;
                    return Ok(None);
                }
                Ok(None) => return Ok(None),
                Ok(Some(m)) => m?,
            };
            let r = match msg {
                Message::Text(t) => match wire::parse(t.as_str()) {
                    Ok(ClientMsg::Hello(h)) => return Ok(Some(h)),
                    Ok(_) => Refused::new(Refusal::Malformed, "send hello first"),
                    Err(r) => r,
                },
                Message::Binary(_) => Refused::new(Refusal::Malformed, "binary frames are refused"),
                Message::Close(_) => return Ok(None),
                Message::Ping(_) | Message::Pong(_) => continue,
            };
            early.refuse(r.reason);
            self.tell(r).await?;
        }
    }

    async fn run(&mut self) -> Result<(), axum::Error> {
        let mut early = Counters::default();
        let hello = self.hello(&mut early).await;
        let hello = match hello {
            Ok(Some(h)) => h,
            other => {
                self.deps.hub.count_unclaimed(&self.robot, &early);
                return other.map(|_| ());
            }
        };
        let agent: String = hello.agent.chars().take(200).collect();
        let grant = self.deps.hub.claim(
            &self.robot,
            &agent,
            hello.hand,
            hello.mode,
            hello.takeover,
            now_ns(),
        );
        let grant = match grant {
            Ok(g) => g,
            Err(busy) => {
                self.deps.hub.count_unclaimed(&self.robot, &early);
                let robot = self.robot.clone();
                self.send(&ServerMsg::Busy {
                    robot,
                    agent: busy.agent,
                    since_s: busy.since_s,
                })
                .await?;
                self.close(CLOSE_BUSY, "another headset drives this robot")
                    .await;
                return Ok(());
            }
        };
        tracing::info!(
            robot = self.robot,
            session = grant.session,
            agent,
            took_over = grant.took_over,
            mode = ?hello.mode,
            "xr session started"
        );
        let mut link = Link::default();
        link.counters = early;
        let session = grant.session;
        let out = self.drive(grant, &mut link).await;
        self.deps.hub.release(&self.robot, session, &link.counters);
        tracing::info!(
            robot = self.robot,
            session,
            accepted = link.counters.accepted,
            published = link.counters.published,
            refused = link.counters.refused_total(),
            "xr session ended"
        );
        out
    }

    async fn drive(&mut self, grant: Grant, link: &mut Link) -> Result<(), axum::Error> {
        let Grant {
            session,
            took_over,
            mut kicked,
        } = grant;
        let key = match self.deps.bus.keys().for_robot(&self.robot) {
            Ok(k) => k.vr_controller(),
            Err(e) => {
                self.close(1011, &e.to_string()).await;
                return Ok(());
            }
        };
        let publisher: Publisher<VrControllerState> = match self.deps.bus.publisher(&key).await {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(robot = self.robot, error = %e, "xr: no publisher");
                self.close(1011, "the bus refused the publisher").await;
                return Ok(());
            }
        };
        let robot = self.robot.clone();
        self.send(&ServerMsg::Welcome {
            robot,
            session,
            max_rate_hz: MAX_RATE_HZ,
            took_over,
        })
        .await?;
        let mut ping = tokio::time::interval(PING_PERIOD);
        let mut status = tokio::time::interval(STATUS_PERIOD);
        let mut heard_ns = now_ns();
        loop {
            tokio::select! {
                by = &mut kicked => {
                    let by = by.unwrap_or_default();
                    self.send(&ServerMsg::TakenOver { by }).await?;
                    self.close(CLOSE_TAKEN_OVER, "another headset took over").await;
                    return Ok(());
                }
                _ = ping.tick() => {
                    if now_ns().saturating_sub(heard_ns) > SILENT_CLOSE_NS {
                        self.close(CLOSE_SILENT, "nothing heard for 5 s").await;
                        return Ok(());
                    }
                    let id = link.clock.ping(now_ns());
                    self.send(&ServerMsg::Ping { id }).await?;
                }
                _ = status.tick() => {
                    let m = self.status(link, session);
                    self.send(&m).await?;
                }
                msg = self.socket.recv() => {
                    let msg = match msg {
                        None | Some(Ok(Message::Close(_))) => return Ok(()),
                        Some(Err(e)) => {
                            // tungstenite's capacity error: a message past the socket's limit.
                            if e.to_string().contains("too long") {
                                link.counters.refuse(Refusal::Oversize);
                            }
                            return Err(e);
                        }
                        Some(Ok(m)) => m,
                    };
                    heard_ns = now_ns();
                    match self.take(msg, link, session, &publisher).await {
                        Taken::Done => {}
                        Taken::Refused(r) => self.tell(r).await?,
                        Taken::Bye => return Ok(()),
                    }
                }
            }
        }
    }

    /// One message of a running session; a refusal to tell the page, if any.
    async fn take(
        &mut self,
        msg: Message,
        link: &mut Link,
        session: u64,
        publisher: &Publisher<VrControllerState>,
    ) -> Taken {
        let recv_ns = now_ns();
        let parsed = match msg {
            Message::Text(t) => wire::parse(t.as_str()),
            Message::Binary(_) => Err(Refused::new(
                Refusal::Malformed,
                "binary frames are refused",
            )),
            Message::Ping(_) | Message::Pong(_) | Message::Close(_) => return Taken::Done,
        };
        let r = match parsed {
            Ok(ClientMsg::Sample(s)) => match link.sample(&s, recv_ns) {
                Ok(mut state) => {
                    // Taken over between two messages: the newcomer drives now.
                    let Some(seq) = self.deps.hub.next_seq(&self.robot, session, recv_ns) else {
                        return Taken::Done;
                    };
                    state.seq = seq;
                    match publisher.put(&state).await {
                        Ok(()) => link.counters.published += 1,
                        Err(e) => {
                            tracing::warn!(robot = self.robot, error = %e, "xr: publish failed");
                        }
                    }
                    return Taken::Done;
                }
                Err(r) => return Taken::Refused(r),
            },
            Ok(ClientMsg::Pong { id, t_ms }) => {
                if link.clock.pong(id, t_ms, recv_ns) {
                    return Taken::Done;
                }
                Refused::new(Refusal::Malformed, format!("pong {id} answers no ping"))
            }
            Ok(ClientMsg::Hello(_)) => Refused::new(Refusal::Malformed, "hello was already sent"),
            Ok(ClientMsg::Bye) => {
                self.close(1000, "bye").await;
                return Taken::Bye;
            }
            Err(r) => r,
        };
        link.counters.refuse(r.reason);
        Taken::Refused(r)
    }

    fn status(&self, link: &mut Link, session: u64) -> ServerMsg {
        let now = now_ns();
        let facts = self.deps.live.hud(&self.robot, now);
        let figures = link.figures(now);
        self.deps.hub.update(
            &self.robot,
            session,
            &link.counters,
            link.clock.best(),
            figures.sample_hz,
        );
        ServerMsg::Status {
            teleop: facts.teleop.map(|(s, age_s)| TeleopHud {
                state: s.state,
                message: s.message,
                recording: s.recording,
                input_age_ms: s.input_age_ms,
                age_s,
            }),
            episode_s: facts.episode_s,
            last_intervention: facts
                .last_intervention
                .map(|(kind, age_s)| InterventionHud { kind, age_s }),
            link: figures,
        }
    }
}
