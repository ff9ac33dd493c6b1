//! Scores and tables: success per task, tasks in a row, average length, in the paper's
//! layouts (Markdown) and as JSON, where nothing measured is null rather than 0.

use std::collections::BTreeMap;

use taco_sim::oracle::Task;

use crate::goals::Protocol;
use crate::rollout::RolloutResult;

/// The score of one policy on one protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolScore {
    pub protocol: Protocol,
    pub rollouts: usize,
    /// Single task: per task name, (successes, rollouts).
    pub per_task: BTreeMap<String, (usize, usize)>,
    /// Fraction of rollouts with at least k tasks done, k = 1..=n.
    pub in_a_row: Vec<f64>,
    pub avg_len: f64,
    /// Mean tasks reached at all (chains go on after a missed subgoal, as in the paper).
    pub mean_achieved: f64,
}

/// Scores the results of one protocol.
pub fn score(protocol: Protocol, results: &[RolloutResult]) -> ProtocolScore {
    let n = results.len().max(1) as f64;
    let depth = match protocol {
        Protocol::Single => 1,
        Protocol::TwoTasks => 2,
        Protocol::Chain => 5,
    };
    let in_a_row = (1..=depth)
        .map(|k| results.iter().filter(|r| r.score >= k).count() as f64 / n)
        .collect();
    let mut per_task: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    if protocol == Protocol::Single {
        for r in results {
            if let Some(t) = r.tasks.first() {
                let e = per_task.entry(t.clone()).or_default();
                e.0 += usize::from(r.score > 0);
                e.1 += 1;
            }
        }
    }
    ProtocolScore {
        protocol,
        rollouts: results.len(),
        per_task,
        in_a_row,
        avg_len: results.iter().map(|r| r.score as f64).sum::<f64>() / n,
        mean_achieved: results.iter().map(|r| r.achieved as f64).sum::<f64>() / n,
    }
}

fn pct(v: f64) -> String {
    format!("{:.1}%", v * 100.0)
}

/// Markdown tables in the paper's layouts, one column (single task) or row (chains) per
/// method: `scores[method][protocol]`.
pub fn markdown(methods: &[(String, BTreeMap<Protocol, ProtocolScore>)], seeds: &str) -> String {
    let mut md = String::new();
    let any = |p: Protocol| methods.iter().any(|(_, s)| s.contains_key(&p));
    if any(Protocol::Single) {
        md.push_str(
            "### Single task, one goal image (success rate; rollouts per task in parentheses)\n\n",
        );
        md.push_str("| Task \\ Method |");
        for (m, _) in methods {
            md.push_str(&format!(" {m} |"));
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(methods.len()));
        md.push('\n');
        let mut averages = vec![Vec::new(); methods.len()];
        for task in Task::all() {
            let name = task.name();
            let cells: Vec<Option<(usize, usize)>> = methods
                .iter()
                .map(|(_, s)| {
                    s.get(&Protocol::Single)
                        .and_then(|s| s.per_task.get(&name).copied())
                })
                .collect();
            if cells.iter().all(Option::is_none) {
                continue;
            }
            md.push_str(&format!("| {name} |"));
            for (i, c) in cells.iter().enumerate() {
                match c {
                    Some((k, n)) if *n > 0 => {
                        let r = *k as f64 / *n as f64;
                        averages[i].push(r);
                        md.push_str(&format!(" {} ({n}) |", pct(r)));
                    }
                    _ => md.push_str(" – |"),
                }
            }
            md.push('\n');
        }
        md.push_str("| **Average over tasks** |");
        for a in &averages {
            // A method without a single rollout has no average: say so, never 0 %.
            if a.is_empty() {
                md.push_str(" no rollouts |");
            } else {
                let v = a.iter().sum::<f64>() / a.len() as f64;
                md.push_str(&format!(" **{}** |", pct(v)));
            }
        }
        md.push_str("\n\n");
    }
    for (p, title, depth) in [
        (
            Protocol::TwoTasks,
            "Two tasks, one goal image (no. of tasks in a row)",
            2,
        ),
        (
            Protocol::Chain,
            "Chains of 5 goal images (no. of instructions in a row)",
            5,
        ),
    ] {
        if !any(p) {
            continue;
        }
        md.push_str(&format!("### {title}\n\n| Method |"));
        for k in 1..=depth {
            md.push_str(&format!(" {k} |"));
        }
        md.push_str(" Avg. Len. | rollouts |\n|---|");
        md.push_str(&"---|".repeat(depth + 2));
        md.push('\n');
        for (m, scores) in methods {
            if let Some(s) = scores.get(&p) {
                md.push_str(&format!("| {m} |"));
                if s.rollouts == 0 {
                    // No goal set of this protocol was found in the held-out play: nothing
                    // was measured, which a 0.00 would hide.
                    md.push_str(&" – |".repeat(depth));
                    md.push_str(" no rollouts | 0 |\n");
                    continue;
                }
                for v in &s.in_a_row {
                    md.push_str(&format!(" {} |", pct(*v)));
                }
                md.push_str(&format!(" {:.2} | {} |\n", s.avg_len, s.rollouts));
            }
        }
        md.push('\n');
    }
    md.push_str(&format!("Seeds: {seeds}\n"));
    md
}

/// The JSON of one method's scores.
pub fn score_json(s: &ProtocolScore) -> serde_json::Value {
    serde_json::json!({
        "protocol": s.protocol.name(),
        "rollouts": s.rollouts,
        // Nothing measured is null, not 0.
        "in_a_row": (s.rollouts > 0).then_some(&s.in_a_row),
        "avg_len": (s.rollouts > 0).then_some(s.avg_len),
        "mean_achieved": (s.rollouts > 0).then_some(s.mean_achieved),
        "per_task": s.per_task.iter().map(|(k, (ok, n))| (k.clone(), serde_json::json!({"success": ok, "rollouts": n, "rate": *ok as f64 / (*n).max(1) as f64}))).collect::<serde_json::Map<_, _>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_protocol_without_rollouts_says_so_instead_of_scoring_zero() {
        let done = RolloutResult {
            protocol: Protocol::Chain,
            start: 0,
            score: 2,
            achieved: 3,
            out_of: 5,
            tasks: vec!["open_drawer".into(); 5],
            steps: 10,
            rejected_commands: 0,
        };
        let table = vec![
            (
                "measured".to_owned(),
                BTreeMap::from([(Protocol::Chain, score(Protocol::Chain, &[done]))]),
            ),
            (
                "empty".to_owned(),
                BTreeMap::from([
                    (Protocol::Chain, score(Protocol::Chain, &[])),
                    (Protocol::Single, score(Protocol::Single, &[])),
                ]),
            ),
        ];
        let md = markdown(&table, "seed 1");
        assert!(
            md.contains("| measured | 100.0% | 100.0% | 0.0% | 0.0% | 0.0% | 2.00 | 1 |"),
            "{md}"
        );
        assert!(
            md.contains("| empty | – | – | – | – | – | no rollouts | 0 |"),
            "{md}"
        );
        assert!(
            md.contains("| **Average over tasks** | no rollouts |"),
            "{md}"
        );
        let j = score_json(&score(Protocol::Chain, &[]));
        assert!(j["avg_len"].is_null() && j["in_a_row"].is_null(), "{j}");
    }
}
