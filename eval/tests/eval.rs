//! The evaluation harness checked against itself: goal sets hold what they claim, and the
//! oracle policy (the recorded commands replayed from the restored start) scores near the
//! ceiling on every protocol — evidence that restoring, stepping and scoring are right.

#![allow(clippy::unwrap_used)] // a test fails loudly by design

use std::collections::BTreeMap;

use taco_eval::node::run_oracle;
use taco_eval::{
    GoalCase, GoalSetConfig, InputSpec, PlayLog, PlayRecorder, Protocol, Rollout, RolloutResult,
    goal_sets, markdown, play_goal_sets, record_play, score,
};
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
    // One case per instance of play: no two cases of a protocol (of a task, for single
    // tasks) share a moment of recorded play.
    let span = |c: &GoalCase| (c.start, *c.goals.last().unwrap());
    let disjoint = |cases: &[&GoalCase]| {
        let mut spans: Vec<(usize, usize)> = cases.iter().map(|c| span(c)).collect();
        spans.sort_unstable();
        spans.windows(2).all(|w| w[0].1 < w[1].0)
    };
    assert!(disjoint(&sets.two_tasks.iter().collect::<Vec<_>>()));
    assert!(disjoint(&sets.chains.iter().collect::<Vec<_>>()));
    for t in per_task.keys() {
        let of_t: Vec<&GoalCase> = sets.single.iter().filter(|c| c.tasks[0][0] == *t).collect();
        assert!(disjoint(&of_t), "{t:?}");
    }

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
        assert!(!taco_eval::goals::solved_idle(&log, c, &cfg));
        while !r.is_done() {
            r.step_action(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gripper], &spec);
        }
        let res = r.result();
        assert_eq!(res.steps, cfg.limit_steps(Protocol::Single, 15));
        results.push(res);
    }
    assert!(!results.is_empty());
    let s = score(Protocol::Single, &results);
    // Cases an idle robot solves are not in the sets at all.
    assert_eq!(s.avg_len, 0.0, "an idle policy scored {:?}", s.in_a_row);
    assert!(sets.idle_solvable > 0, "no free case was found to drop");
    let reference = goal_sets(
        &log,
        &GoalSetConfig {
            keep_idle_solvable: true,
            ..cfg.clone()
        },
    );
    assert_eq!(reference.idle_solvable, 0);
    assert!(
        reference
            .single
            .iter()
            .any(|c| taco_eval::goals::solved_idle(&log, c, &cfg)),
        "the reference's sets keep free cases"
    );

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

/// The recorded play's commands as the relative actions a policy would send: the last
/// command of each policy step as a world-frame step from the rollout's previous target
/// (the inverse of `apply_relative_action`), the gripper as recorded.
fn replay_action(
    r: &Rollout,
    log: &PlayLog,
    step: usize,
    spec: &InputSpec,
    gripper: &mut f32,
) -> [f32; 7] {
    let previous = r.commanded_target();
    let cmd = log
        .commands
        .get(r.case.start + step)
        .and_then(|ticks| ticks.iter().rev().flatten().next());
    let Some(cmd) = cmd else {
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *gripper];
    };
    *gripper = f32::from(cmd.gripper_action);
    let target = taco_proto::na::isometry(&cmd.base_from_tcp);
    let dp = (target.translation.vector - previous.translation.vector) / spec.pos_scale_m;
    let (rx, ry, rz) = (target.rotation * previous.rotation.inverse()).euler_angles();
    let rot = [rx, ry, rz].map(|v| v / spec.rot_scale_rad);
    [dp.x, dp.y, dp.z, rot[0], rot[1], rot[2]]
        .map(|v| v as f32)
        .into_iter()
        .chain([*gripper])
        .collect::<Vec<_>>()
        .try_into()
        .unwrap()
}

/// Drives `case` with [`replay_action`] until it ends or `stop` says so; returns the result
/// and the steps taken.
fn replay(
    case: &GoalCase,
    log: &PlayLog,
    cfg: &GoalSetConfig,
    spec: &InputSpec,
    stop: impl Fn(&Rollout) -> bool,
) -> (RolloutResult, usize) {
    let mut r = Rollout::new(case, log, cfg).unwrap();
    let mut gripper = f32::from(log.states[case.start].gripper_action);
    let mut step = 0;
    while !r.is_done() && !stop(&r) {
        let a = replay_action(&r, log, step, spec, &mut gripper);
        r.step_action(&a, spec);
        step += 1;
    }
    (r.result(), step)
}

/// The chain path is the single-task path for its first subgoal: from the same start, the
/// same actions reach the first subgoal of a chain exactly when (and at the step) they solve
/// it as a single task. (The low first-subgoal success measured in issue 19 came from the goal
/// set — 25 near-copies of one recorded chain — not from the chain's rollout.)
#[test]
fn a_task_solved_as_a_single_goal_is_solved_as_a_chains_first_subgoal_from_the_same_start() {
    let log = record_play(1_000_003, 24.0, 15, |_, _| {});
    let cfg = GoalSetConfig::default();
    let sets = goal_sets(&log, &cfg);
    assert!(sets.chains.len() >= 2, "chains: {}", sets.chains.len());
    let spec = InputSpec {
        cameras: Vec::new(),
        scene_obs: false,
        frame: taco_proto::na::ActionFrame::World,
        pos_scale_m: 0.05,
        rot_scale_rad: 0.2,
    };
    let mut solved = 0;
    for chain in &sets.chains {
        // The single-task case the builder makes from this start ends at the chain's first
        // subgoal with the same task.
        assert_eq!(
            completed(&log.facts[chain.start], &log.facts[chain.goals[0]]),
            chain.tasks[0]
        );
        let single = GoalCase {
            protocol: Protocol::Single,
            start: chain.start,
            goals: vec![chain.goals[0]],
            tasks: vec![chain.tasks[0].clone()],
        };
        let (s, s_steps) = replay(&single, &log, &cfg, &spec, |_| false);
        let (c, c_steps) = replay(chain, &log, &cfg, &spec, |r| r.goal_index() > 0);
        eprintln!(
            "chain at {}: single {} in {s_steps} steps, chain's first subgoal {} in {c_steps}",
            chain.start, s.score, c.score
        );
        if s.score == 1 {
            solved += 1;
            assert_eq!(c.score, 1, "chain at {}: first subgoal missed", chain.start);
            assert_eq!(c_steps, s_steps, "chain at {}", chain.start);
        }
    }
    assert!(solved >= 1, "the replayed play solved no first task at all");
}

/// Short of cases, the builder plays on (the same log, longer) until the counts are met or
/// the cap, and says what is short.
#[test]
fn the_goal_set_builder_plays_on_until_its_counts_or_its_cap() {
    let cfg = GoalSetConfig {
        per_task: 1,
        two_tasks: 4,
        chains: 2,
        ..GoalSetConfig::default()
    };
    let mut r = PlayRecorder::new(1_000_003, 15);
    let found = play_goal_sets(&mut r, &cfg, &[Protocol::Chain], 2.0, 40.0, |_, _| {});
    assert!(found.shortfall.is_empty(), "{:?}", found.shortfall);
    assert_eq!(found.sets.chains.len(), 2);
    assert!(
        found.minutes > 2.0 && found.minutes <= 40.0,
        "{}",
        found.minutes
    );
    assert!((r.log().minutes() - found.minutes).abs() < 1e-3);
    // It stopped as soon as the count was met: a step less had fewer chains.
    let shorter = goal_sets(
        &record_play(1_000_003, found.minutes - 2.0, 15, |_, _| {}),
        &cfg,
    );
    assert!(shorter.chains.len() < 2);

    let cfg = GoalSetConfig {
        chains: 1000,
        ..cfg
    };
    let mut r = PlayRecorder::new(1_000_003, 15);
    let capped = play_goal_sets(
        &mut r,
        &cfg,
        &[Protocol::Chain, Protocol::TwoTasks],
        3.0,
        6.0,
        |_, _| {},
    );
    assert!((capped.minutes - 6.0).abs() < 1e-9);
    let chains = capped.shortfall.iter().find(|s| s.what == "chain").unwrap();
    assert_eq!(chains.wanted, 1000);
    assert_eq!(chains.found, capped.sets.chains.len());
    assert_eq!(
        chains.to_string(),
        format!("chain: {} of 1000", chains.found)
    );
}
