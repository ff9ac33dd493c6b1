//! Where a TCP target may go, in the robot base frame: one definition for the robot-side
//! guard (every robot node) and the teleop/policy safety filter, so the two can never
//! disagree about the reachable region.

/// The region, robot base frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub enum Workspace {
    Box {
        min_m: [f64; 3],
        max_m: [f64; 3],
    },
    /// A hollow cylinder about the base z axis: radius within `[r_min_m, r_max_m]`, height
    /// within `[z_min_m, z_max_m]` (robot_io's shape: too close to the base is as bad as too far).
    Cylinder {
        r_min_m: f64,
        r_max_m: f64,
        z_min_m: f64,
        z_max_m: f64,
    },
}

impl Default for Workspace {
    /// The play table's box: in front of the base, above the table top.
    fn default() -> Self {
        Workspace::Box {
            min_m: [0.2, -0.45, 0.0],
            max_m: [0.8, 0.45, 0.6],
        }
    }
}

/// Why a [`Workspace`] cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("workspace {what} is empty or not finite ({detail})")]
pub struct EmptyWorkspace {
    pub what: &'static str,
    pub detail: String,
}

impl Workspace {
    /// The hollow cylinder teleop offers with `--workspace cylinder`.
    pub fn default_cylinder() -> Self {
        Workspace::Cylinder {
            r_min_m: 0.3,
            r_max_m: 0.8,
            z_min_m: 0.0,
            z_max_m: 0.6,
        }
    }

    /// A non-empty, finite region: clamping onto anything else gives nonsense (or, with a
    /// box whose min exceeds its max, a panic in `f64::clamp`).
    pub fn validate(&self) -> Result<(), EmptyWorkspace> {
        let ordered = |lo: f64, hi: f64| lo.is_finite() && hi.is_finite() && lo < hi;
        match self {
            Workspace::Box { min_m, max_m } => {
                if !(0..3).all(|i| ordered(min_m[i], max_m[i])) {
                    return Err(EmptyWorkspace {
                        what: "box",
                        detail: format!("min {min_m:?}, max {max_m:?}"),
                    });
                }
            }
            Workspace::Cylinder {
                r_min_m,
                r_max_m,
                z_min_m,
                z_max_m,
            } => {
                if !(*r_min_m >= 0.0 && ordered(*r_min_m, *r_max_m) && ordered(*z_min_m, *z_max_m))
                {
                    return Err(EmptyWorkspace {
                        what: "cylinder",
                        detail: format!("r {r_min_m}..{r_max_m}, z {z_min_m}..{z_max_m}"),
                    });
                }
            }
        }
        Ok(())
    }

    /// The nearest point of the region to `p` (`p` itself when inside). Call on a validated
    /// workspace with a finite point.
    pub fn clamp(&self, p: [f64; 3]) -> [f64; 3] {
        match self {
            Workspace::Box { min_m, max_m } => [
                p[0].max(min_m[0]).min(max_m[0]),
                p[1].max(min_m[1]).min(max_m[1]),
                p[2].max(min_m[2]).min(max_m[2]),
            ],
            Workspace::Cylinder {
                r_min_m,
                r_max_m,
                z_min_m,
                z_max_m,
            } => {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                let (x, y) = if r < 1e-12 {
                    (*r_min_m, 0.0)
                } else {
                    let rc = r.max(*r_min_m).min(*r_max_m);
                    (p[0] * rc / r, p[1] * rc / r)
                };
                [x, y, p[2].max(*z_min_m).min(*z_max_m)]
            }
        }
    }

    pub fn contains(&self, p: [f64; 3]) -> bool {
        self.clamp(p) == p
    }

    /// The smallest axis-aligned box around the region (what `RobotStatus` reports).
    pub fn bounding_box(&self) -> ([f64; 3], [f64; 3]) {
        match self {
            Workspace::Box { min_m, max_m } => (*min_m, *max_m),
            Workspace::Cylinder {
                r_max_m,
                z_min_m,
                z_max_m,
                ..
            } => (
                [-r_max_m, -r_max_m, *z_min_m],
                [*r_max_m, *r_max_m, *z_max_m],
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_and_cylinder_clamp_onto_their_boundary() {
        let b = Workspace::default();
        assert_eq!(b.clamp([0.5, 0.0, 0.3]), [0.5, 0.0, 0.3]);
        assert_eq!(b.clamp([5.0, -1.0, -0.2]), [0.8, -0.45, 0.0]);
        assert!(!b.contains([0.1, 0.0, 0.3]));
        let c = Workspace::default_cylinder();
        let p = c.clamp([0.1, 0.0, 0.7]);
        assert!((p[0] - 0.3).abs() < 1e-12 && p[2] == 0.6);
        // On the axis itself: pushed out along +x, not to NaN.
        assert_eq!(c.clamp([0.0, 0.0, 0.3]), [0.3, 0.0, 0.3]);
    }

    #[test]
    fn empty_regions_are_refused() {
        let inverted = Workspace::Box {
            min_m: [0.8, 0.0, 0.0],
            max_m: [0.2, 1.0, 1.0],
        };
        assert!(inverted.validate().is_err());
        let nan = Workspace::Cylinder {
            r_min_m: 0.0,
            r_max_m: f64::NAN,
            z_min_m: 0.0,
            z_max_m: 1.0,
        };
        assert!(nan.validate().is_err());
        assert!(Workspace::default().validate().is_ok());
    }
}
