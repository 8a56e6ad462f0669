//! # sandcell-modeler: from scan views to the object model
//!
//! The plain core of the modeler service (CELL.md §1 step 2), without IPC: every view is moved
//! into the object frame by its joint angles, cut to the field limits, cleaned by Statistical
//! Outlier Removal, registered by ICP against the views before it, merged, down-sampled and
//! segmented into planes; the object model is the convex polytope of those planes and the grasp
//! plane, one face per plane. [`service`] is the process around it.

pub mod convert;
pub mod offline;
pub mod pipeline;
pub mod segment;
pub mod service;

pub use pipeline::{Model, ModelError, ModelFace, ModelParams, View, ViewReport, build_model};
