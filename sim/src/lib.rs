//! Tabletop simulator of the TACO-RL play table: kinematics, interaction rules, renderer,
//! scripted operator, task oracle.
//!
//! - [`layout`]: every dimension of the table, drawer, sliding door, buttons, blocks, container.
//! - [`arm`], [`ik`], [`robot`]: the end effector following absolute targets with velocity and
//!   acceleration limits, and the joint angles of a Panda-like arm for `robot_obs`.
//! - [`scene`]: the objects and the deterministic interaction rules; complete snapshots.
//! - [`render`], [`cameras`]: a flat-shaded z-buffer rasterizer and the static and gripper
//!   RGB-D cameras, published as Foxglove images with calibration and extrinsics.
//! - [`operator`]: the seeded scripted play operator (VR controller samples or EE targets).
//! - [`oracle`]: the 25 tasks of the paper's real-world table as predicates over two states.
//! - [`fast`], [`generate`]: the same messages on a simulated clock, faster than real time, and
//!   `taco sim generate`, which writes the operator's episodes as raw MCAP files.
//! - [`node`]: `taco sim`, the Zenoh node on the wall clock, a driver behind the robot seam;
//!   [`operator_node`]: `taco sim operator`, the operator alone in front of any robot (the
//!   only modules that know the bus).
//!
//! The evaluation harness, a client of this world, is the `taco-eval` crate.

pub mod arm;
pub mod cameras;
pub mod fast;
pub mod generate;
pub mod ik;
pub mod layout;
pub mod node;
pub mod operator;
pub mod operator_node;
pub mod oracle;
pub mod outputs;
pub mod render;
pub mod rng;
pub mod robot;
pub mod scene;
