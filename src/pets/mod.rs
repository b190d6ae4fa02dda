//! PETS (thesis §3.3, algorithm 2): transition datasets, a probabilistic ensemble of dynamics
//! models trained with dfdx, a fast batched forward for planning, and the MPC that plans the
//! leader's actions with trajectory sampling while the followers hold formation.

pub mod dataset;
pub mod fastmath;
pub mod forward;
pub mod model;
pub mod planner;
