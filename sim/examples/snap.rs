//! Writes PNGs of both cameras for a scene after some scripted play: `cargo run -p taco-sim --example snap -- OUT_DIR [SECONDS]`.
#![allow(clippy::print_stdout)]
use taco_sim::cameras::{Cameras, write_depth_png, write_rgb_png};
use taco_sim::operator::{Operator, OperatorConfig, VR_PERIOD_NS};
use taco_sim::scene::Scene;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "snap".into()));
    let seconds: f64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(20.0);
    std::fs::create_dir_all(&out)?;
    let mut scene = Scene::default();
    let mut op = Operator::new(OperatorConfig::default(), &scene);
    let ticks = (seconds * 30.0) as u64;
    for t in 0..ticks {
        for k in 0..3 {
            let s = op.step((t * 3 + k) * VR_PERIOD_NS, &scene);
            if let Some(c) = s.command {
                scene.command(&c)?;
            }
        }
        scene.step(3 * VR_PERIOD_NS);
    }
    let mut cams = Cameras::new();
    cams.render(&scene);
    for (rig, frame) in cams.rigs().iter().zip(cams.frames()) {
        write_rgb_png(&out.join(format!("{}_rgb.png", rig.name)), frame)?;
        write_depth_png(&out.join(format!("{}_depth.png", rig.name)), frame)?;
    }
    println!("wrote {}", out.display());
    Ok(())
}
