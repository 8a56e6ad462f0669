//! Collision-free transitions between two joint poses (CELL.md §1 step 3, lower level).
//!
//! First the straight joint-space line, sampled so that no step moves any point of the object
//! more than `max_step_m`, every sample checked. A colliding line is repaired by the paper's
//! rule for simple obstacles: retract along −x to a plane from which the object can turn
//! freely, move there, approach along +x. When that fails too (a cluttered cell), RRT-Connect
//! searches the joint space and the path found is shortcut.
//!
//! A transition is a polyline of via poses; each leg is a straight line that was checked sample
//! by sample, and the time scaling ([`crate::trajectory`]) stays on it.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sandcell_cell::Joints;

use crate::collision::{Collision, CollisionModel, Phase};
use crate::path::straight_line;

/// How far outside its limits a measured start pose may be [m, m, rad, rad]: a joint held at
/// a pose on its limit (the tilted scan view) rests a few mrad into its hard stop. The same
/// tolerance as the controller's joint-limit stop: a pose the controller accepts can be
/// planned from.
const START_TOLERANCE: Joints = [1e-3, 1e-3, 1e-2, 1e-2];

/// How a transition was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The straight line was free.
    Straight,
    /// Retract along −x, move, approach.
    Repaired,
    /// RRT-Connect and shortcuts.
    Searched,
}

impl Method {
    /// A short name for logs and records.
    pub fn name(self) -> &'static str {
        match self {
            Self::Straight => "straight",
            Self::Repaired => "repaired",
            Self::Searched => "searched",
        }
    }
}

/// A collision-free transition: via poses joined by straight legs.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The via poses, the start first and the goal last.
    pub vias: Vec<Joints>,
    /// How it was found.
    pub method: Method,
}

impl Transition {
    /// Every sample of every leg, as checked (the shared via poses once).
    pub fn samples(&self, model: &CollisionModel, max_step_m: f64) -> Vec<Joints> {
        let mut out: Vec<Joints> = vec![self.vias[0]];
        for leg in self.vias.windows(2) {
            out.extend(
                straight_line(&leg[0], &leg[1], model.reach_m(), max_step_m).into_iter().skip(1),
            );
        }
        out
    }
}

/// No transition could be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransitionError {
    /// The start pose itself collides.
    #[error("the start pose {q:?} collides: {collision}")]
    StartCollides {
        /// The pose.
        q: Joints,
        /// What collides.
        collision: Collision,
    },
    /// The goal pose itself collides.
    #[error("the goal pose {q:?} collides: {collision}")]
    GoalCollides {
        /// The pose.
        q: Joints,
        /// What collides.
        collision: Collision,
    },
    /// A pose is outside the joint limits.
    #[error("pose {q:?} is outside the joint limits")]
    OutsideLimits {
        /// The pose.
        q: Joints,
    },
    /// Neither the line, nor its repair, nor the search found a free path.
    #[error(
        "no collision-free path from {from:?} to {to:?}: the straight line hits ({line}), the retract-move-approach repair fails, and RRT-Connect found nothing in {iterations} iterations"
    )]
    NoPath {
        /// Start.
        from: Joints,
        /// Goal.
        to: Joints,
        /// Why the straight line failed.
        line: Box<Collision>,
        /// Search iterations spent.
        iterations: usize,
    },
}

/// Settings of the transition planner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct TransitionParams {
    /// The most any point of the object may move between two checked samples, m.
    pub max_step_m: f64,
    /// RRT-Connect: the longest tree edge, in weighted joint distance (m of object motion).
    pub rrt_step_m: f64,
    /// RRT-Connect: iterations before giving up.
    pub rrt_iterations: usize,
    /// Shortcut attempts on a path found by the search.
    pub shortcut_attempts: usize,
    /// Seed of the search: the same seed, the same path.
    pub seed: u64,
}

impl Default for TransitionParams {
    fn default() -> Self {
        Self {
            max_step_m: 1e-3,
            rrt_step_m: 0.05,
            rrt_iterations: 5000,
            shortcut_attempts: 200,
            seed: 1,
        }
    }
}

/// Plans transitions in one collision model.
#[derive(Debug)]
pub struct Planner<'a> {
    model: &'a CollisionModel,
    params: TransitionParams,
}

impl<'a> Planner<'a> {
    /// A planner for `model`.
    pub fn new(model: &'a CollisionModel, params: TransitionParams) -> Self {
        Self { model, params }
    }

    /// Checks the straight line from `a` to `b` in `phase`.
    pub fn check_line(&self, a: &Joints, b: &Joints, phase: Phase) -> Result<(), Collision> {
        let samples = straight_line(a, b, self.model.reach_m(), self.params.max_step_m);
        self.model.check_path(&samples, phase).map_err(|(_, c)| c)
    }

    /// The x of the plane from which the object turns freely in front of the belt: its every
    /// point within `reach` of the head stays a margin short of the belt surface (clamped to
    /// the joint limits).
    pub fn safe_x(&self) -> f64 {
        let g = self.model.geometry();
        let x = g.belt.x_m - g.head_offset_x_m - self.model.reach_m() - 2.0 * self.model.margin_m();
        x.clamp(g.limits.min[0], g.limits.max[0])
    }

    /// A collision-free transition from `q0` to `q1` (free motion).
    pub fn plan(&self, q0: &Joints, q1: &Joints) -> Result<Transition, TransitionError> {
        let limits = &self.model.geometry().limits;
        // A measured start may sit a hair outside a limit (a joint resting on its stop): within
        // the tolerance it is taken at the limit.
        let mut start = *q0;
        for j in 0..4 {
            let near = q0[j] >= limits.min[j] - START_TOLERANCE[j]
                && q0[j] <= limits.max[j] + START_TOLERANCE[j];
            if near {
                start[j] = q0[j].clamp(limits.min[j], limits.max[j]);
            }
        }
        let q0 = &start;
        for q in [q0, q1] {
            if !limits.contains(q) {
                return Err(TransitionError::OutsideLimits { q: *q });
            }
        }
        if let Err(collision) = self.model.check(q0, Phase::Free) {
            // A start at the belt (the robot stopped in contact): leave it straight along −x
            // first, then plan from there.
            let back = [self.safe_x().min(q0[0]), q0[1], q0[2], q0[3]];
            let leaves = back != *q0
                && self.model.check(q0, Phase::Contact).is_ok()
                && self.check_line(q0, &back, Phase::Contact).is_ok()
                && self.model.check(&back, Phase::Free).is_ok();
            if !leaves {
                return Err(TransitionError::StartCollides { q: *q0, collision });
            }
            let rest = self.plan(&back, q1)?;
            let mut vias = vec![*q0];
            vias.extend(rest.vias);
            return Ok(Transition { vias, method: Method::Repaired });
        }
        self.model
            .check(q1, Phase::Free)
            .map_err(|collision| TransitionError::GoalCollides { q: *q1, collision })?;
        let line = match self.check_line(q0, q1, Phase::Free) {
            Ok(()) => return Ok(Transition { vias: vec![*q0, *q1], method: Method::Straight }),
            Err(collision) => collision,
        };
        if let Some(vias) = self.repair(q0, q1) {
            return Ok(Transition { vias, method: Method::Repaired });
        }
        match self.search(q0, q1) {
            Some(vias) => Ok(Transition { vias, method: Method::Searched }),
            None => Err(TransitionError::NoPath {
                from: *q0,
                to: *q1,
                line: Box::new(line),
                iterations: self.params.rrt_iterations,
            }),
        }
    }

    /// The paper's rule: retract along −x to the safe plane, move there, approach along +x.
    fn repair(&self, q0: &Joints, q1: &Joints) -> Option<Vec<Joints>> {
        let x = self.safe_x();
        let back0 = [x.min(q0[0]), q0[1], q0[2], q0[3]];
        let back1 = [x.min(q1[0]), q1[1], q1[2], q1[3]];
        let mut vias = vec![*q0];
        for via in [back0, back1, *q1] {
            if via != *vias.last()? {
                vias.push(via);
            }
        }
        let free =
            vias.windows(2).all(|leg| self.check_line(&leg[0], &leg[1], Phase::Free).is_ok());
        free.then_some(vias)
    }

    fn distance(&self, a: &Joints, b: &Joints) -> f64 {
        crate::path::max_point_motion(&[0, 1, 2, 3].map(|j| b[j] - a[j]), self.model.reach_m())
    }

    /// `from` moved towards `to` by at most one RRT step.
    fn steer(&self, from: &Joints, to: &Joints) -> Joints {
        let d = self.distance(from, to);
        if d <= self.params.rrt_step_m {
            return *to;
        }
        let f = self.params.rrt_step_m / d;
        [0, 1, 2, 3].map(|j| from[j] + f * (to[j] - from[j]))
    }

    /// RRT-Connect (Kuffner & LaValle 2000) between `q0` and `q1`, then shortcuts.
    fn search(&self, q0: &Joints, q1: &Joints) -> Option<Vec<Joints>> {
        let limits = &self.model.geometry().limits;
        let mut rng = ChaCha8Rng::seed_from_u64(self.params.seed);
        // Each tree: nodes and their parents.
        let mut trees: [Vec<(Joints, usize)>; 2] = [vec![(*q0, 0)], vec![(*q1, 0)]];
        let mut active = 0;
        for _ in 0..self.params.rrt_iterations {
            let sample: Joints =
                [0, 1, 2, 3].map(|j| rng.random_range(limits.min[j]..=limits.max[j]));
            // Extend the active tree one step towards the sample.
            let Some(new) = self.extend(&mut trees[active], &sample) else {
                active = 1 - active;
                continue;
            };
            // Connect the other tree to the new node as far as it goes.
            let target = trees[active][new].0;
            let other = 1 - active;
            while let Some(reached) = self.extend(&mut trees[other], &target) {
                if trees[other][reached].0 == target {
                    let path_a = Self::branch(&trees[active], new);
                    let path_b = Self::branch(&trees[other], reached);
                    let (mut from_start, from_goal) =
                        if active == 0 { (path_a, path_b) } else { (path_b, path_a) };
                    from_start.extend(from_goal.into_iter().rev().skip(1));
                    return Some(self.shortcut(from_start, &mut rng));
                }
            }
            active = other;
        }
        None
    }

    /// One step of `tree` towards `target`; the new node's index, or `None` when blocked.
    fn extend(&self, tree: &mut Vec<(Joints, usize)>, target: &Joints) -> Option<usize> {
        let nearest = (0..tree.len())
            .min_by(|&a, &b| {
                self.distance(&tree[a].0, target).total_cmp(&self.distance(&tree[b].0, target))
            })
            .unwrap_or(0);
        let from = tree[nearest].0;
        let to = self.steer(&from, target);
        if to == from || self.check_line(&from, &to, Phase::Free).is_err() {
            return None;
        }
        tree.push((to, nearest));
        Some(tree.len() - 1)
    }

    /// The poses from a tree's root to node `i`.
    fn branch(tree: &[(Joints, usize)], mut i: usize) -> Vec<Joints> {
        let mut out = vec![tree[i].0];
        while i != 0 {
            i = tree[i].1;
            out.push(tree[i].0);
        }
        out.reverse();
        out
    }

    /// Replaces stretches of the path by straight lines where those are free.
    fn shortcut(&self, mut vias: Vec<Joints>, rng: &mut ChaCha8Rng) -> Vec<Joints> {
        for _ in 0..self.params.shortcut_attempts {
            if vias.len() < 3 {
                break;
            }
            let i = rng.random_range(0..vias.len() - 2);
            let j = rng.random_range(i + 2..vias.len());
            if self.check_line(&vias[i], &vias[j], Phase::Free).is_ok() {
                vias.drain(i + 1..j);
            }
        }
        vias
    }
}
