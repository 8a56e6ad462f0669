//! # sandcell-planner: what to sand in which order, and how to move there
//!
//! The planner (CELL.md §1 step 3, §5): a library without IPC, and the process around it:
//!
//! - [`order`]: the face order over a cost matrix (paper eq. 12 evaluated on the planned
//!   transitions): the paper's genetic algorithm, exact Held–Karp dynamic programming for up to
//!   16 faces, and brute force to check both;
//! - [`lspb`]: linear segments with parabolic blends, synchronised over the joints;
//! - [`poses`]: the joint poses that present each face to the belt;
//! - [`reach`]: why a face cannot be sanded (joint limit, beyond reach, collision, no path);
//! - [`path`]: straight transitions sampled by the object's motion, and their eq. 12 cost;
//! - [`collision`]: GJK checks of a pose against the cell's convex bodies, with a margin;
//! - [`transition`]: collision-free transitions: the straight line, the retract-move-approach
//!   repair, RRT-Connect with shortcuts;
//! - [`trajectory`]: time scaling of a transition's legs into 1 kHz samples;
//! - [`job`]: the plan of a whole job: poses, order, segments;
//! - [`config`]: the planner's settings;
//! - [`service`]: the planner process (`sandcell service planner`).

pub mod collision;
pub mod config;
pub mod job;
pub mod lspb;
pub mod order;
pub mod path;
pub mod poses;
pub mod reach;
pub mod service;
pub mod trajectory;
pub mod transition;
