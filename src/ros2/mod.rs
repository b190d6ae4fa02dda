//! ROS 2 without ROS: the wire formats that let a session appear in the ROS graph over
//! rmw_zenoh (CDR messages, type names and hashes, keys, liveliness tokens, attachments) and
//! a recording become a ROS 2 bag. The live node itself is the bus's (`bus::ros`); nothing here
//! opens a socket.

pub mod bag;
pub mod cdr;
pub mod messages;
pub mod rmw;
pub mod types;
