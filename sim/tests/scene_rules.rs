//! Every interaction rule and every one of the 25 oracle predicates, on scripted motions of
//! the simulated robot (no hand-made states: the rules must produce them).

use taco_proto::{CommandSource, EeCommand, Pose, SceneState, WireMessage};
use taco_sim::arm::ArmLimits;
use taco_sim::layout as l;
use taco_sim::oracle::{Facts, Place, Side, Task, completed, holds};
use taco_sim::scene::{Grasp, Scene, Surface, down_with_yaw};

const DT_NS: u64 = 33_333_333;
const OPEN: i8 = -1;
const CLOSE: i8 = 1;

fn command(scene: &mut Scene, pos: [f64; 3], yaw_deg: f64, gripper: i8) {
    let q = down_with_yaw(yaw_deg.to_radians());
    let cmd = EeCommand {
        stamp_ns: 0,
        seq: 0,
        base_from_tcp: Pose {
            pos_m: pos,
            quat_xyzw: [q.i, q.j, q.k, q.w],
        },
        gripper_action: gripper,
        source: CommandSource::Script,
    };
    scene.command(&cmd).expect("a valid command");
}

/// Commands the target and steps until the TCP is there and the gripper has settled.
fn go(scene: &mut Scene, pos: [f64; 3], yaw_deg: f64, gripper: i8) {
    command(scene, pos, yaw_deg, gripper);
    for _ in 0..150 {
        scene.step(DT_NS);
    }
    let p = scene.base_from_tcp().translation.vector;
    let err = ((p.x - pos[0]).powi(2) + (p.y - pos[1]).powi(2) + (p.z - pos[2]).powi(2)).sqrt();
    assert!(err < 1e-3, "TCP did not reach {pos:?}: {err} m off");
}

fn block(scene: &Scene, i: usize) -> [f64; 3] {
    let p = scene.blocks()[i].pos_m;
    [p.x, p.y, p.z]
}

/// Picks block `i` from where it is: above, down, close, up to `lift_z`.
fn pick(scene: &mut Scene, i: usize, yaw_deg: f64, lift_z: f64) {
    let [x, y, z] = block(scene, i);
    go(scene, [x, y, z + 0.12], yaw_deg, OPEN);
    go(scene, [x, y, z], yaw_deg, OPEN);
    go(scene, [x, y, z], yaw_deg, CLOSE);
    assert_eq!(
        scene.grasp(),
        Some(Grasp::Block(i)),
        "block {i} was not grasped"
    );
    go(scene, [x, y, lift_z], yaw_deg, CLOSE);
}

/// Lowers the held block to just above `(x, y, surface_z)` and lets go.
fn place(scene: &mut Scene, x: f64, y: f64, surface_z: f64, yaw_deg: f64) {
    let z = surface_z + l::BLOCK_HALF_M + 0.004;
    go(scene, [x, y, z + 0.1], yaw_deg, CLOSE);
    go(scene, [x, y, z], yaw_deg, CLOSE);
    go(scene, [x, y, z], yaw_deg, OPEN);
    assert_eq!(scene.grasp(), None);
    go(scene, [x, y, z + 0.1], yaw_deg, OPEN);
}

fn facts(scene: &Scene) -> Facts {
    Facts::of(scene)
}

fn only(scene_start: &Facts, scene_now: &Facts, expected: &[Task]) {
    let done = completed(scene_start, scene_now);
    for t in expected {
        assert!(
            done.contains(t),
            "{} should hold; completed: {:?}",
            t.name(),
            names(&done)
        );
    }
}

fn names(tasks: &[Task]) -> Vec<String> {
    tasks.iter().map(Task::name).collect()
}

#[test]
fn the_oracle_knows_25_distinct_tasks() {
    let all = Task::all();
    assert_eq!(all.len(), 25);
    let mut n = names(&all);
    n.sort();
    n.dedup();
    assert_eq!(n.len(), 25);
    for t in &all {
        assert_eq!(Task::from_name(&t.name()), Some(*t));
    }
    // Nothing holds between a state and itself.
    let s = Scene::default();
    assert!(completed(&facts(&s), &facts(&s)).is_empty());
}

#[test]
fn a_fresh_scene_rests_every_block_on_its_surface() {
    let s = Scene::default();
    assert_eq!(s.support(0), Some(Surface::Table));
    assert_eq!(s.support(1), Some(Surface::Table));
    assert_eq!(s.support(2), Some(Surface::DrawerTop));
}

#[test]
fn grasp_lift_carry_and_place_on_the_drawer_top_and_the_container() {
    let mut s = Scene::default();
    let start = facts(&s);
    pick(&mut s, 0, 0.0, 0.2);
    assert!(
        (block(&s, 0)[2] - 0.2).abs() < 2e-3,
        "the block rides with the TCP"
    );
    only(&start, &facts(&s), &[Task::Lift(Place::Table)]);
    assert!(!holds(Task::Lift(Place::DrawerTop), &start, &facts(&s)));

    // Carried: the block keeps its place between the fingers.
    go(&mut s, [0.58, 0.2, 0.25], 0.0, CLOSE);
    let [x, y, _] = block(&s, 0);
    assert!((x - 0.58).abs() < 1e-3 && (y - 0.2).abs() < 1e-3);
    let before_place = facts(&s);
    place(&mut s, 0.58, 0.2, l::CABINET_TOP_Z_M, 0.0);
    assert_eq!(s.support(0), Some(Surface::DrawerTop));
    only(
        &before_place,
        &facts(&s),
        &[Task::PlaceOn(Place::DrawerTop)],
    );

    // From the drawer top into the container.
    let start = facts(&s);
    pick(&mut s, 0, 0.0, 0.25);
    only(&start, &facts(&s), &[Task::Lift(Place::DrawerTop)]);
    let c = l::CONTAINER_RECT.center();
    place(&mut s, c[0], c[1], l::CONTAINER_FLOOR_Z_M + 0.02, 0.0);
    assert_eq!(s.support(0), Some(Surface::Container));
    only(&start, &facts(&s), &[Task::PlaceOn(Place::Container)]);
    let start = facts(&s);
    pick(&mut s, 0, 0.0, 0.2);
    only(&start, &facts(&s), &[Task::Lift(Place::Container)]);
}

#[test]
fn a_closing_gripper_misses_a_block_it_is_not_aligned_with_or_not_around() {
    let mut s = Scene::default();
    let [x, y, z] = block(&s, 0);
    // Yaw 45° off the block's faces.
    go(&mut s, [x, y, z + 0.1], 45.0, OPEN);
    go(&mut s, [x, y, z], 45.0, OPEN);
    go(&mut s, [x, y, z], 45.0, CLOSE);
    assert_eq!(s.grasp(), None);
    assert!(
        s.robot().arm().gripper_width_m() < 1e-6,
        "fingers close on nothing"
    );
    // 3 cm beside it.
    let mut s = Scene::default();
    go(&mut s, [x + 0.03, y, z + 0.1], 0.0, OPEN);
    go(&mut s, [x + 0.03, y, z], 0.0, OPEN);
    go(&mut s, [x + 0.03, y, z], 0.0, CLOSE);
    assert_eq!(s.grasp(), None);
    // Above it: the fingers close over its top.
    let mut s = Scene::default();
    go(&mut s, [x, y, z + 0.04], 0.0, OPEN);
    go(&mut s, [x, y, z + 0.04], 0.0, CLOSE);
    assert_eq!(s.grasp(), None);
    assert_eq!(block(&s, 0), [x, y, z], "a missed block does not move");
}

#[test]
fn a_grasped_block_turns_with_the_tcp_yaw_and_rotations_are_recognised() {
    let mut s = Scene::default();
    let start = facts(&s);
    pick(&mut s, 1, 0.0, 0.12);
    let [x, y, _] = l::BLOCK_START[1];
    go(&mut s, [x, y, 0.12], 80.0, CLOSE);
    assert!((s.blocks()[1].yaw_rad().to_degrees() - 80.0).abs() < 0.1);
    assert!(
        !holds(Task::Rotate(Side::Left), &start, &facts(&s)),
        "still in the gripper"
    );
    place(&mut s, x, y, 0.0, 80.0);
    only(&start, &facts(&s), &[Task::Rotate(Side::Left)]);
    assert!(!holds(Task::Rotate(Side::Right), &start, &facts(&s)));

    let start = facts(&s);
    pick(&mut s, 1, 80.0, 0.12);
    go(&mut s, [x, y, 0.12], -5.0, CLOSE);
    place(&mut s, x, y, 0.0, -5.0);
    only(&start, &facts(&s), &[Task::Rotate(Side::Right)]);
}

#[test]
fn the_drawer_follows_its_handle_and_carries_what_is_inside() {
    let mut s = Scene::default();
    let start = facts(&s);
    let [hx, hy, hz] = l::drawer_handle(0.0);
    go(&mut s, [hx, hy, hz + 0.1], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::DrawerHandle));
    assert!((s.robot().arm().gripper_width_m() - l::HANDLE_THICKNESS_M).abs() < 1e-9);
    // Pulling past the travel stops the drawer at 0.2 m; the handle then slips out.
    go(&mut s, [hx - 0.18, hy, hz], 90.0, CLOSE);
    assert!((s.drawer_m() - 0.18).abs() < 1e-6);
    only(&start, &facts(&s), &[Task::OpenDrawer]);
    go(&mut s, [hx - 0.18, hy, hz], 90.0, OPEN);
    go(&mut s, [hx - 0.18, hy, hz + 0.1], 90.0, OPEN);

    // Put a block inside the open drawer.
    let inner = l::drawer_inner(s.drawer_m());
    let (ix, iy) = (inner.min_m[0] + 0.05, 0.25);
    let before = facts(&s);
    pick(&mut s, 2, 0.0, 0.25);
    place(&mut s, ix, iy, l::DRAWER_FLOOR_Z_M, 0.0);
    assert_eq!(s.support(2), Some(Surface::DrawerInside));
    only(&before, &facts(&s), &[Task::PlaceOn(Place::Drawer)]);

    // Closing moves the block with the drawer.
    let start = facts(&s);
    let [hx, hy, hz] = l::drawer_handle(s.drawer_m());
    go(&mut s, [hx, hy, hz + 0.1], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::DrawerHandle));
    go(&mut s, [hx + 0.15, hy, hz], 90.0, CLOSE);
    assert!((s.drawer_m() - 0.03).abs() < 1e-6);
    assert!(
        (block(&s, 2)[0] - (ix + 0.15)).abs() < 1e-6,
        "the block rides the drawer"
    );
    assert_eq!(s.support(2), Some(Surface::DrawerInside));
    only(&start, &facts(&s), &[Task::CloseDrawer]);
    assert!(!holds(Task::OpenDrawer, &start, &facts(&s)));

    // Open again a little and lift the block out of the drawer.
    go(&mut s, [hx + 0.0, hy, hz], 90.0, CLOSE);
    go(&mut s, [hx + 0.0, hy, hz], 90.0, OPEN);
    go(&mut s, [hx, hy, hz + 0.1], 90.0, OPEN);
    let start = facts(&s);
    pick(&mut s, 2, 0.0, 0.2);
    only(&start, &facts(&s), &[Task::Lift(Place::Drawer)]);
}

#[test]
fn a_handle_slips_out_when_the_tcp_moves_away_from_it() {
    let mut s = Scene::default();
    let [hx, hy, hz] = l::drawer_handle(0.0);
    go(&mut s, [hx, hy, hz], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::DrawerHandle));
    go(&mut s, [hx, hy, hz + 0.1], 90.0, CLOSE);
    assert_eq!(s.grasp(), None);
    assert_eq!(s.drawer_m(), 0.0, "lifting does not move the drawer");
}

#[test]
fn the_sliding_door_follows_its_handle_within_its_travel() {
    let mut s = Scene::default();
    let start = facts(&s);
    let [hx, hy, hz] = l::slider_handle(0.0);
    go(&mut s, [hx, hy, hz + 0.1], 0.0, OPEN);
    go(&mut s, [hx, hy, hz], 0.0, OPEN);
    go(&mut s, [hx, hy, hz], 0.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::SliderHandle));
    go(&mut s, [hx, hy + 0.25, hz], 0.0, CLOSE);
    assert!((s.slider_m() - 0.25).abs() < 1e-6);
    only(&start, &facts(&s), &[Task::MoveSlider(Side::Left)]);
    let start = facts(&s);
    // Pushing past the stop holds the door at 0 and the handle slips.
    go(&mut s, [hx, hy - 0.02, hz], 0.0, CLOSE);
    assert!(
        s.slider_m().abs() < 1e-3,
        "slider at {} grasp {:?}",
        s.slider_m(),
        s.grasp()
    );
    only(&start, &facts(&s), &[Task::MoveSlider(Side::Right)]);
}

#[test]
fn blocks_go_in_and_out_of_the_slider() {
    let mut s = Scene::default();
    let start = facts(&s);
    pick(&mut s, 1, 0.0, 0.25);
    place(&mut s, 0.67, -0.1, l::SLIDER_FLOOR_Z_M, 0.0);
    assert_eq!(s.support(1), Some(Surface::SliderFloor));
    only(&start, &facts(&s), &[Task::PlaceOn(Place::Slider)]);
    let start = facts(&s);
    let [x, y, z] = block(&s, 1);
    go(&mut s, [x, y, z + 0.1], 0.0, OPEN);
    go(&mut s, [x, y, z], 0.0, OPEN);
    go(&mut s, [x, y, z], 0.0, CLOSE);
    go(&mut s, [x, y, z + 0.02], 0.0, CLOSE);
    assert!(
        !holds(Task::Lift(Place::Slider), &start, &facts(&s)),
        "2 cm is not a lift"
    );
    go(&mut s, [x, y, z + 0.035], 0.0, CLOSE);
    only(&start, &facts(&s), &[Task::Lift(Place::Slider)]);
}

#[test]
fn a_closed_gripper_pushes_a_block_and_an_open_one_does_not() {
    let mut s = Scene::default();
    let start = facts(&s);
    let [x, y, z] = block(&s, 1);
    // Closed fingers at low height, beside the block, moving +y through it.
    go(&mut s, [x, y - 0.06, z + 0.1], 0.0, CLOSE);
    go(&mut s, [x, y - 0.06, z - 0.01], 0.0, CLOSE);
    go(&mut s, [x, y + 0.09, z - 0.01], 0.0, CLOSE);
    let [bx, by, bz] = block(&s, 1);
    assert!((bx - x).abs() < 1e-9 && (bz - z).abs() < 1e-9);
    assert!(by - y > 0.1, "pushed {} m", by - y);
    only(&start, &facts(&s), &[Task::Push(Side::Left)]);
    assert!(!holds(Task::Push(Side::Right), &start, &facts(&s)));

    let start = facts(&s);
    go(&mut s, [bx, by + 0.06, z + 0.1], 0.0, CLOSE);
    go(&mut s, [bx, by + 0.06, z - 0.01], 0.0, CLOSE);
    go(&mut s, [bx, by - 0.09, z - 0.01], 0.0, CLOSE);
    only(&start, &facts(&s), &[Task::Push(Side::Right)]);

    // Open fingers pass through (the sim is kinematic): nothing moves.
    let mut s = Scene::default();
    go(&mut s, [x, y - 0.06, z - 0.01], 0.0, OPEN);
    go(&mut s, [x, y + 0.09, z - 0.01], 0.0, OPEN);
    assert_eq!(block(&s, 1), [x, y, z]);
}

#[test]
fn a_block_pushed_off_the_drawer_top_falls_to_the_table() {
    let mut s = Scene::default();
    let [x, y, z] = block(&s, 2);
    go(&mut s, [x + 0.05, y, z + 0.1], 0.0, CLOSE);
    go(&mut s, [x + 0.05, y, z - 0.01], 0.0, CLOSE);
    // Pushing toward −x carries it over the cabinet's front edge.
    go(&mut s, [x - 0.12, y, z - 0.01], 0.0, CLOSE);
    assert_eq!(s.support(2), Some(Surface::Table));
    assert!((block(&s, 2)[2] - l::BLOCK_HALF_M).abs() < 1e-9);
}

#[test]
fn stacking_and_unstacking_and_a_stack_losing_its_base() {
    let mut s = Scene::default();
    let start = facts(&s);
    let [x1, y1, _] = block(&s, 1);
    pick(&mut s, 0, 0.0, 0.2);
    place(&mut s, x1, y1, l::BLOCK_SIZE_M, 0.0);
    assert_eq!(s.support(0), Some(Surface::Block(1)));
    assert!((block(&s, 0)[2] - 0.075).abs() < 1e-9);
    only(&start, &facts(&s), &[Task::Stack]);

    let start = facts(&s);
    pick(&mut s, 0, 0.0, 0.2);
    only(&start, &facts(&s), &[Task::Unstack]);
    place(&mut s, 0.34, -0.08, 0.0, 0.0);
    only(&start, &facts(&s), &[Task::Unstack]);
    assert!(!holds(Task::Stack, &start, &facts(&s)));

    // Stack again, then take the bottom block out from under it: the top one drops.
    pick(&mut s, 0, 0.0, 0.2);
    place(&mut s, x1, y1, l::BLOCK_SIZE_M, 0.0);
    let [bx, by, bz] = block(&s, 1);
    go(&mut s, [bx, by + 0.12, bz], 0.0, OPEN);
    // Grasp the bottom block from the side cannot happen; lift it by placing the top block
    // elsewhere is the normal path. Here we check gravity directly: move the base block away.
    s.set_block(1, [bx, by + 0.15, bz], 0.0);
    assert_eq!(s.support(0), Some(Surface::Table));
    assert!((block(&s, 0)[2] - l::BLOCK_HALF_M).abs() < 1e-9);
}

#[test]
fn buttons_toggle_their_light_once_per_press() {
    for (k, &[bx, by]) in l::BUTTON_XY_M.iter().enumerate() {
        let mut s = Scene::default();
        let start = facts(&s);
        let press_z = l::BUTTON_REST_TOP_Z_M - 0.010;
        go(&mut s, [bx, by, press_z + 0.08], 0.0, CLOSE);
        go(&mut s, [bx, by, press_z], 0.0, CLOSE);
        assert!(s.lights_on()[k]);
        assert!((s.button_depth_m()[k] - 0.010).abs() < 1e-9);
        // Holding the button down does not toggle again.
        for _ in 0..30 {
            s.step(DT_NS);
        }
        assert!(s.lights_on()[k]);
        only(&start, &facts(&s), &[Task::Light { light: k, on: true }]);
        for other in 0..3 {
            if other != k {
                assert!(!s.lights_on()[other]);
            }
        }
        go(&mut s, [bx, by, press_z + 0.08], 0.0, CLOSE);
        assert_eq!(s.button_depth_m()[k], 0.0, "the cap springs back");
        let on = facts(&s);
        // A shallow touch (5 mm) does not toggle.
        go(&mut s, [bx, by, l::BUTTON_REST_TOP_Z_M - 0.005], 0.0, CLOSE);
        assert!(s.lights_on()[k]);
        go(&mut s, [bx, by, press_z + 0.08], 0.0, CLOSE);
        go(&mut s, [bx, by, press_z], 0.0, CLOSE);
        assert!(!s.lights_on()[k]);
        only(
            &on,
            &facts(&s),
            &[Task::Light {
                light: k,
                on: false,
            }],
        );
        assert!(!holds(Task::Light { light: k, on: true }, &on, &facts(&s)));
    }
}

fn busy_scene() -> Scene {
    let mut s = Scene::default();
    let [hx, hy, hz] = l::drawer_handle(0.0);
    go(&mut s, [hx, hy, hz], 90.0, OPEN);
    go(&mut s, [hx, hy, hz], 90.0, CLOSE);
    go(&mut s, [hx - 0.1, hy, hz], 90.0, CLOSE);
    go(&mut s, [hx - 0.1, hy, hz], 90.0, OPEN);
    let [bx, by] = l::BUTTON_XY_M[1];
    go(&mut s, [bx, by, l::BUTTON_REST_TOP_Z_M - 0.01], 0.0, CLOSE);
    pick(&mut s, 0, 0.0, 0.2);
    go(&mut s, [0.4, 0.0, 0.15], 30.0, CLOSE);
    s
}

#[test]
fn a_snapshot_restores_exactly_through_the_wire() {
    let mut s = busy_scene();
    let snap = s.snapshot(7);
    assert_eq!(snap.grasped.as_deref(), Some("block_red"));
    let bytes = snap.encode().unwrap();
    let decoded = SceneState::decode(&bytes).unwrap();
    let mut restored = Scene::restore(&decoded, ArmLimits::default()).unwrap();
    let again = restored.snapshot(7);
    assert_eq!(again.seq, snap.seq + 1);
    let strip = |mut x: SceneState| {
        x.seq = 0;
        x
    };
    assert_eq!(strip(again), strip(snap.clone()));
    // The restored scene carries on with the grasp: lifting takes the block along.
    command(&mut restored, [0.4, 0.0, 0.25], 30.0, CLOSE);
    for _ in 0..60 {
        restored.step(DT_NS);
    }
    assert_eq!(restored.grasp(), Some(Grasp::Block(0)));
    assert!((block(&restored, 0)[2] - 0.25).abs() < 1e-3);
}

#[test]
fn restore_refuses_incomplete_or_inconsistent_states() {
    let mut s = Scene::default();
    let good = s.snapshot(1);
    let mut bad = good.clone();
    bad.objects.retain(|o| o.name != "block_green");
    assert!(Scene::restore(&bad, ArmLimits::default()).is_err());
    let mut bad = good.clone();
    bad.arm_joints_rad.pop();
    assert!(Scene::restore(&bad, ArmLimits::default()).is_err());
    let mut bad = good.clone();
    bad.grasped = Some("teapot".into());
    assert!(Scene::restore(&bad, ArmLimits::default()).is_err());
    let mut bad = good.clone();
    bad.joints[0].position = 0.5;
    assert!(Scene::restore(&bad, ArmLimits::default()).is_err());
    let mut bad = good;
    bad.base_from_tcp.pos_m[0] = f64::NAN;
    assert!(Scene::restore(&bad, ArmLimits::default()).is_err());
}

#[test]
fn bad_commands_are_rejected_or_clamped_and_counted_and_nothing_panics() {
    let mut s = Scene::default();
    let home = *s.base_from_tcp();
    let mut cmd = EeCommand {
        stamp_ns: 0,
        seq: 1,
        base_from_tcp: Pose {
            pos_m: [f64::NAN, 0.0, 0.2],
            quat_xyzw: [1.0, 0.0, 0.0, 0.0],
        },
        gripper_action: 1,
        source: CommandSource::Teleop,
    };
    assert!(s.command(&cmd).is_err());
    cmd.base_from_tcp.pos_m = [0.5, 0.0, f64::INFINITY];
    assert!(s.command(&cmd).is_err());
    cmd.base_from_tcp.pos_m = [0.5, 0.0, 0.2];
    cmd.base_from_tcp.quat_xyzw = [0.0, 0.0, 0.0, 2.0];
    assert!(s.command(&cmd).is_err());
    cmd.base_from_tcp.quat_xyzw = [1.0, 0.0, 0.0, 0.0];
    cmd.gripper_action = 0;
    assert!(s.command(&cmd).is_err());
    for _ in 0..10 {
        s.step(DT_NS);
    }
    assert_eq!(
        *s.base_from_tcp(),
        home,
        "rejected commands do not move the arm"
    );
    cmd.gripper_action = -1;
    cmd.base_from_tcp.pos_m = [5.0, -9.0, -1.0];
    s.command(&cmd).unwrap();
    let counters = s.robot().arm().counters();
    assert_eq!(
        (counters.rejected, counters.clamped, counters.accepted),
        (4, 1, 1)
    );
    for _ in 0..200 {
        s.step(DT_NS);
    }
    let p = s.base_from_tcp().translation.vector;
    assert!((p.x - 0.8).abs() < 1e-6 && (p.y + 0.45).abs() < 1e-6 && p.z.abs() < 1e-6);
}

#[test]
fn a_handle_grasped_near_the_end_of_its_bar_holds() {
    let mut s = Scene::default();
    let [hx, hy, hz] = l::drawer_handle(0.0);
    let (x, y) = (hx + 0.015, hy + 0.045);
    go(&mut s, [x, y, hz], 90.0, OPEN);
    go(&mut s, [x, y, hz], 90.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::DrawerHandle));
    go(&mut s, [x - 0.15, y, hz], 90.0, CLOSE);
    assert_eq!(s.grasp(), Some(Grasp::DrawerHandle));
    assert!((s.drawer_m() - 0.15).abs() < 1e-6);
}

#[test]
fn sliding_sideways_under_a_button_cap_does_not_toggle_it() {
    let mut s = Scene::default();
    let [bx, by] = l::BUTTON_XY_M[0];
    let low = l::BUTTON_REST_TOP_Z_M - 0.011;
    go(&mut s, [bx - 0.1, by, low], 0.0, CLOSE);
    go(&mut s, [bx, by, low], 0.0, CLOSE);
    assert!(s.button_depth_m()[0] > l::BUTTON_TRIGGER_M);
    assert!(!s.lights_on()[0], "a sideways entry is not a press");
}

#[test]
fn moving_the_drawer_by_hand_moves_what_is_inside() {
    let mut s = Scene::default();
    s.set_joints(0.2, 0.0);
    let inner = l::drawer_inner(0.2);
    s.set_block(
        0,
        [inner.min_m[0] + 0.05, 0.25, l::DRAWER_FLOOR_Z_M + 0.03],
        0.0,
    );
    assert_eq!(s.support(0), Some(Surface::DrawerInside));
    s.set_joints(0.05, 0.0);
    assert!((block(&s, 0)[0] - (inner.min_m[0] + 0.05 + 0.15)).abs() < 1e-9);
    assert_eq!(s.support(0), Some(Surface::DrawerInside));
}

#[test]
fn a_block_pushed_into_the_container_footprint_does_not_climb_onto_its_floor() {
    let mut s = Scene::default();
    let c = l::CONTAINER_RECT.center();
    // Stand a block on the table just beside the container, then push it in along −y.
    s.set_block(1, [c[0], c[1] + 0.13, l::BLOCK_HALF_M], 0.0);
    let [x, y, z] = block(&s, 1);
    go(&mut s, [x, y + 0.06, z + 0.1], 0.0, CLOSE);
    go(&mut s, [x, y + 0.06, z - 0.01], 0.0, CLOSE);
    go(&mut s, [x, c[1] + 0.06, z - 0.01], 0.0, CLOSE);
    let [bx, by, bz] = block(&s, 1);
    assert!(
        l::CONTAINER_RECT
            .shrink(l::CONTAINER_WALL_M)
            .contains(bx, by),
        "pushed to {by}, not over the container floor"
    );
    assert_eq!(bz, l::BLOCK_HALF_M, "it stays at table height");
}
