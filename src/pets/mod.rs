//! PETS (thesis §3.3, algorithm 2): transition datasets, a probabilistic ensemble of dynamics
//! models trained with dfdx, a fixed-order matrix kernel for planning (the same bits on every
//! x86-64 path), counter-based random streams for the rollouts, and the MPC that plans the
//! leader's actions with trajectory sampling while the followers hold formation.

pub mod amx;
pub mod dataset;
pub mod fastmath;
pub mod imagined;
pub mod kernel;
pub mod learn;
pub mod model;
pub mod planner;
pub mod streams;
pub mod tensors;
