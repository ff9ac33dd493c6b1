//! Line charts as PNG, drawn here with `image` (no font stack to install): learning curves,
//! Q values and rollout success against training steps, one line per training seed, a colour
//! per algorithm; axis ticks carry numbers in a built-in 3×5 digit font, and the report's
//! caption says what each colour and axis is.

use std::path::Path;

use anyhow::Context as _;
use image::{Rgb, RgbImage};
use serde_json::Value;

use super::Layout;
use super::plan::Plan;
use super::stages::{ALGORITHMS, served_name};

const W: u32 = 640;
const H: u32 = 360;
const LEFT: u32 = 56;
const RIGHT: u32 = 20;
const TOP: u32 = 12;
const BOTTOM: u32 = 28;

/// Blue LMP, orange TACO-RL, green CQL+HER (matplotlib's first three).
pub fn colour(algorithm: &str) -> Rgb<u8> {
    match algorithm {
        "lmp" => Rgb([31, 119, 180]),
        "tacorl" => Rgb([255, 127, 14]),
        "cql-her" => Rgb([44, 160, 44]),
        _ => Rgb([127, 127, 127]),
    }
}

/// 3×5 glyphs, rows top to bottom, bit 2 = left column.
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'k' => [4, 5, 6, 5, 5],
        '%' => [5, 1, 2, 4, 5],
        _ => return None,
    })
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, colour: Rgb<u8>) {
    const SCALE: i64 = 2;
    for (i, c) in s.chars().enumerate() {
        let Some(g) = glyph(c) else { continue };
        let x0 = x + i as i64 * 4 * SCALE;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..SCALE {
                        for dx in 0..SCALE {
                            put(
                                img,
                                x0 + col * SCALE + dx,
                                y + row as i64 * SCALE + dy,
                                colour,
                            );
                        }
                    }
                }
            }
        }
    }
}

fn text_width(s: &str) -> i64 {
    s.chars().count() as i64 * 8 - 2
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>) {
    let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as i64;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            put(img, x.round() as i64 + dx, y.round() as i64 + dy, c);
        }
    }
}

fn label(v: f64) -> String {
    let a = v.abs();
    if a >= 10_000.0 {
        format!("{:.0}k", v / 1000.0)
    } else if a >= 100.0 || v == v.round() {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// One line of a chart.
pub struct Series {
    pub colour: Rgb<u8>,
    pub points: Vec<(f64, f64)>,
}

/// Draws `series` (x = training step) to `path`; nothing when no series has two points.
pub fn chart(path: &Path, series: &[Series], percent: bool) -> anyhow::Result<bool> {
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if !series.iter().any(|s| s.points.len() >= 2) {
        return Ok(false);
    }
    let (mut x0, mut x1) = (0.0f64, pts.iter().map(|p| p.0).fold(f64::MIN, f64::max));
    let (mut y0, mut y1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if percent {
        (y0, y1) = (0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-9 {
        (y0, y1) = (y0 - 0.5, y1 + 0.5);
    }
    x0 = x0.min(pts.iter().map(|p| p.0).fold(f64::MAX, f64::min));
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let (pw, ph) = (f64::from(W - LEFT - RIGHT), f64::from(H - TOP - BOTTOM));
    let to_px = |(x, y): (f64, f64)| {
        (
            f64::from(LEFT) + (x - x0) / (x1 - x0) * pw,
            f64::from(TOP) + (1.0 - (y - y0) / (y1 - y0)) * ph,
        )
    };
    let grey = Rgb([200, 200, 200]);
    let ink = Rgb([60, 60, 60]);
    for i in 0..=4 {
        let f = f64::from(i) / 4.0;
        let y = y0 + (y1 - y0) * f;
        let (_, py) = to_px((x0, y));
        line(
            &mut img,
            (f64::from(LEFT), py),
            (f64::from(W - RIGHT), py),
            grey,
        );
        let s = if percent {
            format!("{:.0}%", y * 100.0)
        } else {
            label(y)
        };
        text(
            &mut img,
            i64::from(LEFT) - 6 - text_width(&s),
            py as i64 - 5,
            &s,
            ink,
        );
        let x = x0 + (x1 - x0) * f;
        let (px, _) = to_px((x, y0));
        line(
            &mut img,
            (px, f64::from(TOP)),
            (px, f64::from(H - BOTTOM)),
            grey,
        );
        let s = label(x);
        text(
            &mut img,
            px as i64 - text_width(&s) / 2,
            i64::from(H - BOTTOM) + 8,
            &s,
            ink,
        );
    }
    for s in series {
        for w in s.points.windows(2) {
            line(&mut img, to_px(w[0]), to_px(w[1]), s.colour);
        }
        if let [p] = s.points.as_slice() {
            let (x, y) = to_px(*p);
            line(&mut img, (x - 3.0, y), (x + 3.0, y), s.colour);
        }
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(true)
}

/// `(step, value)` of `key` in a run's `metrics.jsonl` lines of `split`.
fn metric(run: &Path, split: &str, key: &str) -> Vec<(f64, f64)> {
    let Ok(text) = std::fs::read_to_string(run.join("metrics.jsonl")) else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["split"] == split)
        .filter_map(|v| Some((v["step"].as_f64()?, v[key].as_f64()?)))
        .collect()
}

/// (file, metrics split, algorithms, metric key, percent axis, caption).
type Chart<'a> = (&'a str, &'a str, &'a [&'a str], &'a str, bool, String);

/// The preset's plots: `(file relative to the report, caption)`.
pub fn write(layout: &Layout, plan: &Plan, preset: &str) -> anyhow::Result<Vec<(String, String)>> {
    let legend =
        "blue LMP, orange TACO-RL, green CQL+HER; one line per training seed; x: optimizer step";
    let charts: [Chart<'_>; 4] = [
        (
            "loss-lmp",
            "train",
            &["lmp"],
            "loss",
            false,
            "LMP training loss (logistic NLL + KL)".into(),
        ),
        (
            "q1-bellman",
            "train",
            &["tacorl", "cql-her"],
            "q1_bellman",
            false,
            "Bellman error of Q1, TACO-RL and CQL+HER".into(),
        ),
        (
            "q1-data",
            "train",
            &["tacorl", "cql-her"],
            "q1_data",
            false,
            "Q1 of the dataset's plans/actions, TACO-RL and CQL+HER".into(),
        ),
        (
            "rollout-success",
            "select",
            &["lmp", "tacorl", "cql-her"],
            "success",
            true,
            format!(
                "single-task rollout success on the selection seed {} (the checkpoint selection's score)",
                plan.select.seed
            ),
        ),
    ];
    let mut out = Vec::new();
    for (file, split, algorithms, key, percent, caption) in charts {
        let mut series = Vec::new();
        for &seed in &plan.seeds {
            for a in ALGORITHMS
                .iter()
                .map(|&a| served_name(a))
                .filter(|a| algorithms.contains(a))
            {
                let points = metric(&layout.run(preset, seed, a), split, key);
                if !points.is_empty() {
                    series.push(Series {
                        colour: colour(a),
                        points,
                    });
                }
            }
        }
        let rel = format!("plots/{preset}-{file}.png");
        if chart(&layout.out.join(&rel), &series, percent)? {
            out.push((rel, format!("{caption} ({legend}).")));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_draws_its_lines_in_their_colours_and_skips_empty_ones() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let s = [
            Series {
                colour: colour("lmp"),
                points: vec![(0.0, 1.0), (100.0, 0.5), (200.0, 0.25)],
            },
            Series {
                colour: colour("tacorl"),
                points: vec![(0.0, 0.2), (200.0, 0.9)],
            },
        ];
        assert!(chart(&path, &s, false).unwrap());
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (W, H));
        let count = |c: Rgb<u8>| img.pixels().filter(|p| **p == c).count();
        assert!(count(colour("lmp")) > 200 && count(colour("tacorl")) > 200);
        assert!(
            !chart(
                &dir.path().join("none.png"),
                &[Series {
                    colour: colour("lmp"),
                    points: vec![(1.0, 1.0)]
                }],
                false
            )
            .unwrap()
        );
        assert!(!dir.path().join("none.png").exists());
    }
}
