//! The WebXR socket's frames: each line of the input is one text message from the headset
//! page, parsed as the socket parses it and taken by one session's link as the socket does
//! (samples ~11 ms apart, pings between them, pongs to its clock). A sample the link accepts must be a
//! `taco.VrControllerState` the wire accepts.

use taco_proto::WireMessage;
use taco_web::xr::link::Link;
use taco_web::xr::wire::{ClientMsg, parse};

pub fn run(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let mut link = Link::default();
    let mut recv_ns: u64 = 1_797_206_400_000_000_000;
    for (i, line) in text.split('\n').enumerate() {
        recv_ns += 11_000_000;
        if i % 4 == 0 {
            // The socket pings the page a few times a second.
            link.clock.ping(recv_ns);
        }
        match parse(line) {
            Ok(ClientMsg::Sample(s)) => {
                if let Ok(state) = link.sample(&s, recv_ns)
                    && let Err(e) = state.encode()
                {
                    panic!("the link accepted a sample the wire refuses: {e}: {line}");
                }
            }
            Ok(ClientMsg::Pong { id, t_ms }) => {
                link.clock.pong(id, t_ms, recv_ns);
                let _ = link.clock.to_host_ns(t_ms);
            }
            Ok(_) | Err(_) => {}
        }
        let _ = link.figures(recv_ns);
    }
}
