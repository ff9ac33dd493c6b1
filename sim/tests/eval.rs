//! The evaluation harness checked against itself: goal sets hold what they claim, and the
//! oracle policy (the recorded commands replayed from the restored start) scores near the
//! ceiling on every protocol — evidence that restoring, stepping and scoring are right.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;

use taco_sim::eval::{GoalSetConfig, Protocol, goal_sets, markdown, record_play, score};
use taco_sim::eval_node::run_oracle;
use taco_sim::oracle::completed;

#[test]
fn goal_sets_hold_exactly_their_tasks_and_the_oracle_scores_near_the_ceiling() {
    let log = record_play(1_000_003, 12.0, 15, |_, _| {});
    assert_eq!(log.rate_hz, 15);
    assert_eq!(log.states.len(), log.commands.len() + 1);
    let cfg = GoalSetConfig {
        per_task: 6,
        two_tasks: 40,
        chains: 12,
        ..GoalSetConfig::default()
    };
    let sets = goal_sets(&log, &cfg);
    assert!(sets.single.len() >= 20, "single: {}", sets.single.len());
    assert!(
        sets.two_tasks.len() >= 10,
        "two tasks: {}",
        sets.two_tasks.len()
    );
    assert!(!sets.chains.is_empty(), "no chain of five in 12 minutes");

    // What each case claims, recomputed from the log.
    let mut per_task = BTreeMap::new();
    for c in &sets.single {
        let done = completed(&log.facts[c.start], &log.facts[c.goals[0]]);
        assert_eq!(done, c.tasks[0], "single case at {}", c.start);
        assert_eq!(done.len(), 1);
        assert!(c.goals[0] - c.start <= cfg.limit_steps(Protocol::Single, 15));
        *per_task.entry(done[0]).or_insert(0) += 1;
    }
    assert!(per_task.values().all(|&n| n <= cfg.per_task));
    assert!(
        per_task.len() >= 8,
        "only {} distinct tasks: {per_task:?}",
        per_task.len()
    );
    for c in &sets.two_tasks {
        assert_eq!(
            completed(&log.facts[c.start], &log.facts[c.goals[0]]).len(),
            2
        );
    }
    for c in &sets.chains {
        assert_eq!(c.goals.len(), 5);
        let mut prev = c.start;
        for (g, t) in c.goals.iter().zip(&c.tasks) {
            assert_eq!(&completed(&log.facts[prev], &log.facts[*g]), t);
            assert_eq!(t.len(), 1);
            prev = *g;
        }
    }
    // Shortest first, as the reference sorts them.
    assert!(
        sets.two_tasks
            .windows(2)
            .all(|w| w[0].recorded_steps() <= w[1].recorded_steps())
    );

    let mut table = Vec::new();
    let mut scores = BTreeMap::new();
    for p in [Protocol::Single, Protocol::TwoTasks, Protocol::Chain] {
        let results = run_oracle(&log, sets.get(p), &cfg).unwrap();
        let s = score(p, &results);
        let full = *s.in_a_row.last().unwrap();
        eprintln!(
            "oracle {}: {:?} avg len {:.2} ({} rollouts)",
            p.name(),
            s.in_a_row,
            s.avg_len,
            s.rollouts
        );
        assert!(
            full >= 0.8,
            "oracle on {}: only {:.0}% complete",
            p.name(),
            full * 100.0
        );
        scores.insert(p, s);
    }
    table.push(("oracle".to_owned(), scores));
    let md = markdown(&table, "seed 1000003");
    assert!(md.contains("| Task \\ Method | oracle |"), "{md}");
    assert!(md.contains("| **Average over tasks** |"));
    assert!(md.contains("| Method | 1 | 2 | 3 | 4 | 5 | Avg. Len. | rollouts |"));
}

#[test]
fn a_policy_that_does_nothing_scores_nothing() {
    use taco_sim::eval::{InputSpec, Rollout};
    let log = record_play(5, 4.0, 15, |_, _| {});
    let cfg = GoalSetConfig::default();
    let sets = goal_sets(&log, &cfg);
    let spec = InputSpec {
        cameras: Vec::new(),
        scene_obs: false,
        frame: taco_proto::na::ActionFrame::World,
        pos_scale_m: 0.04,
        rot_scale_rad: 0.1,
    };
    let mut results = Vec::new();
    for c in sets.single.iter().take(10) {
        let mut r = Rollout::new(c, &log, &cfg).unwrap();
        // Zero motion, gripper as at the start: a task cannot happen by itself.
        let gripper = f32::from(log.states[c.start].gripper_action);
        while !r.is_done() {
            r.step_action(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper], &spec);
        }
        let res = r.result();
        assert_eq!(res.steps, cfg.limit_steps(Protocol::Single, 15));
        results.push(res);
    }
    assert!(!results.is_empty());
    let s = score(Protocol::Single, &results);
    assert!(s.avg_len < 0.2, "an idle policy scored {:?}", s.in_a_row);

    // A chain goes on to the next subgoal when one times out (as the paper): an idle policy
    // sits through all five limits and reaches none in a row.
    let long = record_play(1_000_003, 12.0, 15, |_, _| {});
    let chain = &goal_sets(&long, &cfg).chains[0];
    let mut r = Rollout::new(chain, &long, &cfg).unwrap();
    let gripper = f32::from(long.states[chain.start].gripper_action);
    let mut goals_seen = std::collections::BTreeSet::new();
    while !r.is_done() {
        goals_seen.insert(r.goal_index());
        r.step_action(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper], &spec);
    }
    let res = r.result();
    assert_eq!(goals_seen.len(), 5, "every subgoal was shown");
    assert_eq!(res.steps, 5 * cfg.limit_steps(Protocol::Chain, 15));
    assert_eq!(res.score, 0);
}
