//! The report's critic diagnostics: what the Q-functions of TACO-RL and CQL+HER did over
//! training, read from each run's `metrics.jsonl` — when behaviour cloning ended, how well the
//! critic fitted its targets (Bellman error at its best and at the end), where Q of the data
//! ended against the reward's range, and the conservative multiplier α′. A critic whose Q of
//! the data falls below zero (every reward is ≥ 0) is being pushed down by the conservative
//! penalty faster than the rewards pull it up: its actor then maximises a Q that ranks
//! nothing, which is the first thing to look at when TACO-RL does not beat LMP.

use std::fmt::Write as _;
use std::path::Path;

use serde_json::{Value, json};

/// One run's critic over training.
#[derive(Debug, Clone, PartialEq)]
pub struct Critic {
    pub bc_end_step: Option<u64>,
    pub best_bellman: (u64, f64),
    pub last_step: u64,
    pub last_bellman: f64,
    pub last_q_data: f64,
    pub last_q_target: f64,
    pub last_alpha_prime: Option<f64>,
}

impl Critic {
    /// From the lines of a `metrics.jsonl`; `None` without any training line carrying Q.
    pub fn from_metrics(text: &str) -> Option<Self> {
        let rows: Vec<Value> = text
            .lines()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .filter(|v| v["split"] == "train" && v["q1_bellman"].is_f64())
            .collect();
        let last = rows.last()?;
        let num = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let step = |v: &Value| v["step"].as_u64().unwrap_or(0);
        let best = rows
            .iter()
            .map(|v| (step(v), num(v, "q1_bellman")))
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        Some(Self {
            bc_end_step: rows.iter().find(|v| v["bc"] == 0.0).map(step),
            best_bellman: best,
            last_step: step(last),
            last_bellman: num(last, "q1_bellman"),
            last_q_data: num(last, "q1_data"),
            last_q_target: num(last, "q_target"),
            last_alpha_prime: last["alpha_prime"].as_f64(),
        })
    }

    /// Q of the data below zero: pushed under the rewards' range.
    pub fn sank(&self) -> bool {
        self.last_q_data < 0.0
    }

    pub fn to_json(&self) -> Value {
        json!({
            "bc_end_step": self.bc_end_step,
            "best_bellman": {"step": self.best_bellman.0, "q1_bellman": self.best_bellman.1},
            "last": {
                "step": self.last_step, "q1_bellman": self.last_bellman,
                "q1_data": self.last_q_data, "q_target": self.last_q_target,
                "alpha_prime": self.last_alpha_prime,
            },
            "q_data_below_zero": self.sank(),
        })
    }
}

/// The diagnostics section for `runs` = (seed, method, run directory); the markdown and the
/// JSON. Methods without a critic (LMP) are skipped.
pub fn section(runs: &[(u64, &str, &Path)]) -> (String, Value) {
    let mut md = String::new();
    let mut out = Vec::new();
    let mut rows = Vec::new();
    for &(seed, method, dir) in runs {
        let Ok(text) = std::fs::read_to_string(dir.join("metrics.jsonl")) else {
            continue;
        };
        let Some(c) = Critic::from_metrics(&text) else {
            continue;
        };
        rows.push(format!(
            "| {seed} | {method} | {} | {:.1} (step {}) | {:.1} | {:.2} | {:.2} | {} |",
            c.bc_end_step.map_or("—".into(), |s| s.to_string()),
            c.best_bellman.1,
            c.best_bellman.0,
            c.last_bellman,
            c.last_q_data,
            c.last_q_target,
            c.last_alpha_prime.map_or("—".into(), |a| format!("{a:.2}")),
        ));
        out.push((seed, method, c));
    }
    if out.is_empty() {
        return (md, Value::Null);
    }
    md.push_str("### Critic diagnostics\n\n");
    md.push_str(
        "From each run's `metrics.jsonl` (training lines): the step behaviour cloning ended, \
         Q1's Bellman error at its lowest and at the last step, Q1 of the data's plans/actions, \
         the bootstrap target and the conservative multiplier α′ at the last step. Rewards are \
         0 or the reward scale (10), so a converged Q of the data lies in [0, 10].\n\n",
    );
    md.push_str("| seed | method | BC ended | Bellman, best | Bellman, last | Q1(data), last | target, last | α′, last |\n|---|---|---|---|---|---|---|---|\n");
    for r in &rows {
        let _ = writeln!(md, "{r}");
    }
    let sank: Vec<String> = out
        .iter()
        .filter(|(_, _, c)| c.sank())
        .map(|(s, m, c)| format!("{m} seed {s} ({:.1})", c.last_q_data))
        .collect();
    md.push('\n');
    if sank.is_empty() {
        md.push_str("No critic's Q of the data ended below zero.\n\n");
    } else {
        let alphas: Vec<String> = out
            .iter()
            .filter_map(|(_, _, c)| c.last_alpha_prime.map(|a| format!("{a:.2}")))
            .collect();
        let _ = writeln!(
            md,
            "Q of the data ended below zero — below every reward — for {}. The conservative \
             penalty outweighs the rewards there and the bootstrap follows it down: α′ starts at \
             1 and its Adam moves log α′ by at most 3e-4 a step, so after a few thousand steps it \
             is still {} (the reference trains 1 M steps, where it settles). Such a critic ranks \
             nothing, and what TACO-RL can gain over LMP at this scale comes from its \
             behaviour-cloned actor and fine-tuned decoder, not from its Q.\n",
            sank.join(", "),
            alphas.join(" / ")
        );
    }
    let json = Value::Array(
        out.iter()
            .map(|(s, m, c)| json!({"seed": s, "method": m, "critic": c.to_json()}))
            .collect(),
    );
    (md, json)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a test fails loudly
mod tests {
    use super::*;

    #[test]
    fn a_critic_is_read_from_its_training_lines() {
        let text = [
            r#"{"split":"train","step":50,"bc":1.0,"q1_bellman":30.0,"q1_data":2.0,"q_target":6.0,"alpha_prime":1.0}"#,
            r#"{"split":"val","step":125,"q1_bellman":1.0,"q1_data":3.0}"#,
            r#"{"split":"train","step":100,"bc":0.0,"q1_bellman":5.0,"q1_data":4.0,"q_target":4.0,"alpha_prime":0.9}"#,
            r#"{"split":"train","step":150,"bc":0.0,"q1_bellman":90.0,"q1_data":-8.0,"q_target":-7.5,"alpha_prime":0.8}"#,
            "not json",
        ]
        .join("\n");
        let c = Critic::from_metrics(&text).unwrap();
        assert_eq!(c.bc_end_step, Some(100));
        assert_eq!(c.best_bellman, (100, 5.0));
        assert_eq!(
            (c.last_step, c.last_bellman, c.last_q_data),
            (150, 90.0, -8.0)
        );
        assert_eq!(c.last_alpha_prime, Some(0.8));
        assert!(c.sank());
        assert_eq!(
            Critic::from_metrics(r#"{"split":"train","step":1,"loss":2.0}"#),
            None
        );
    }

    #[test]
    fn the_section_names_the_critics_that_sank() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        for (d, q) in [(&a, 4.0), (&b, -12.0)] {
            std::fs::create_dir_all(d).unwrap();
            let line = format!(
                r#"{{"split":"train","step":10,"bc":0.0,"q1_bellman":3.0,"q1_data":{q},"q_target":{q},"alpha_prime":0.7}}"#
            );
            std::fs::write(d.join("metrics.jsonl"), line).unwrap();
        }
        let (md, json) = section(&[(1, "tacorl", &a), (2, "tacorl", &b), (1, "lmp", dir.path())]);
        assert!(
            md.contains("| 2 | tacorl | 10 | 3.0 (step 10) | 3.0 | -12.00 | -12.00 | 0.70 |"),
            "{md}"
        );
        assert!(md.contains("for tacorl seed 2 (-12.0)"), "{md}");
        assert_eq!(json.as_array().unwrap().len(), 2);
        assert_eq!(json[1]["critic"]["q_data_below_zero"], true);
    }
}
