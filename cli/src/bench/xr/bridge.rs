//! Part 1 of `taco bench xr`: one sample at a time over the bridge and as a bare put, alternating
//! (see the parent module for what is timed).

use std::time::{Duration, Instant};

use anyhow::ensure;
use taco_bus::{Bus, Delivery, RawSample};
use taco_proto::{VrControllerState, WireMessage};

use super::{Pad, Path, Rig, SAMPLE_PERIOD, WARMUP};

/// Which path and index a `vr/controller` arrival carries.
fn tag_of(s: &RawSample) -> Option<(Path, usize)> {
    let m = VrControllerState::decode(&s.payload.to_bytes()).ok()?;
    let path = if m.trackpad_pressed {
        Path::Bare
    } else {
        Path::Bridge
    };
    Some((path, (m.trigger * 1000.0).round() as usize))
}

/// Part 1: (bridge ns, bare ns, lost per path, stray arrivals).
pub(super) async fn bridge(
    rig: &mut Rig,
    peer: &Bus,
    n: usize,
) -> anyhow::Result<(Vec<u64>, Vec<u64>, [u64; 2], u64)> {
    let mut sub = peer
        .raw_subscriber(&peer.keys().vr_controller(), Delivery::Queue(1024))
        .await?;
    let pad = |tag: usize| Pad {
        x: 0.0,
        grip: false,
        trigger: (tag % 1000) as f64 / 1000.0,
    };
    // Until one sample of each path arrived: routes settle after the subscription.
    for path in [Path::Bridge, Path::Bare] {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            rig.send(path, pad(999)).await?;
            let until = Instant::now() + Duration::from_millis(200);
            if rig
                .pump(&mut sub, until, |s| tag_of(s) == Some((path, 999)))
                .await?
                .is_some()
            {
                break;
            }
            ensure!(
                Instant::now() < deadline,
                "no {path:?} sample arrived on vr/controller within 10 s (link: {})",
                rig.link
            );
        }
    }
    let (mut times, mut lost, mut strays) = ([Vec::new(), Vec::new()], [0u64; 2], 0u64);
    let slot = SAMPLE_PERIOD / 2;
    let mut next = Instant::now();
    for i in 0..n + WARMUP {
        let order = if i % 2 == 0 {
            [Path::Bridge, Path::Bare]
        } else {
            [Path::Bare, Path::Bridge]
        };
        for path in order {
            next += slot;
            rig.pump(&mut sub, next, |_| {
                strays += 1;
                false
            })
            .await?;
            let sent = rig.send(path, pad(i)).await?;
            let until = Instant::now() + Duration::from_millis(500);
            let want = Some((path, i % 1000));
            let got = rig
                .pump(&mut sub, until, |s| {
                    let hit = tag_of(s) == want;
                    strays += u64::from(!hit);
                    hit
                })
                .await?;
            let k = usize::from(path == Path::Bare);
            match got {
                Some(s) if i >= WARMUP => times[k].push(s.received_ns.saturating_sub(sent)),
                Some(_) => {}
                None => lost[k] += 1,
            }
            next = next.max(Instant::now());
        }
    }
    let [bridge, bare] = times;
    Ok((bridge, bare, lost, strays))
}
