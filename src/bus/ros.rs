//! The session as a ROS 2 node over rmw_zenoh (`--ros2`), on the Zenoh session the bus already
//! has: a node token and one per publisher and subscription under `@ros2_lv/<domain>/…`, CDR
//! samples on `<domain>/<topic>/<type>/<hash>` with rmw_zenoh's attachment, and `/skyhaul/goal`
//! read like a `cmd/waypoint`. Samples go through an outbox like the bus's own (dropped, never
//! waited for), so a ROS subscriber that stalls slows nothing.

use super::outbox::{Attachment, Outbox};
use crate::record::messages::{MetricsMsg, RewardMsg, StateMsg};
use crate::record::stream::LogClock;
use crate::record::SceneGeometry;
use crate::ros2::messages::{step_messages, GOAL, PUBLISHED};
use crate::ros2::rmw::{self, EntityKind, NodeName, Qos};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Mutex;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// The default `ROS_DOMAIN_ID`.
pub const DEFAULT_DOMAIN: u32 = 0;
/// The largest domain id ROS 2 accepts.
pub const MAX_DOMAIN: u32 = 232;

/// How the session appears to ROS 2.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosOptions {
    /// `ROS_DOMAIN_ID` (0–232).
    pub domain: u32,
}

/// The domain from `--ros-domain-id`, else `ROS_DOMAIN_ID`, else 0; out of range is an error.
pub fn domain_from(flag: Option<u32>, env: Option<&str>) -> Result<u32, String> {
    let domain = match (flag, env.map(str::trim).filter(|e| !e.is_empty())) {
        (Some(d), _) => d,
        (None, Some(e)) => e
            .parse()
            .map_err(|_| format!("ROS_DOMAIN_ID={e:?} is not a number (0-{MAX_DOMAIN})"))?,
        (None, None) => DEFAULT_DOMAIN,
    };
    if domain > MAX_DOMAIN {
        return Err(format!(
            "ROS domain id {domain} is out of range (0-{MAX_DOMAIN})"
        ));
    }
    Ok(domain)
}

/// A ROS node name from a session id (letters, digits and `_`, starting with a letter).
pub fn node_name(session_id: &str) -> String {
    let safe: String = session_id
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("skyhaul_{safe}")
}

/// The live ROS 2 node.
pub struct RosNode {
    node: NodeName,
    outbox: Outbox,
    gids: Vec<[u8; 16]>,
    sequences: Vec<AtomicI64>,
    _tokens: Vec<LivelinessToken>,
    goal: Subscriber<FifoChannelHandler<Sample>>,
    geometry: SceneGeometry,
    /// The recording's log time, driven as the recorder's is: stamps are its log times.
    clock: Mutex<LogClock>,
}

impl RosNode {
    /// Declares the node, its publishers and its goal subscription on `session`.
    pub fn declare(
        session: &Session,
        opts: &RosOptions,
        session_id: &str,
        scenario: &crate::scenario::Scenario,
    ) -> Result<RosNode, String> {
        let node = NodeName {
            domain: opts.domain,
            zid: session.zid().to_string(),
            node_id: 0,
            namespace: "/".into(),
            name: node_name(session_id),
        };
        let e = |e: zenoh::Error| e.to_string();
        let mut tokens = vec![session
            .liveliness()
            .declare_token(node.node_token())
            .wait()
            .map_err(e)?];
        let (mut publishers, mut gids) = (Vec::new(), Vec::new());
        for (k, topic) in PUBLISHED.iter().enumerate() {
            let token = node.endpoint_token(
                k as u32 + 1,
                EntityKind::Publisher,
                topic.name,
                topic.ty,
                Qos::keep_last(topic.depth),
            );
            publishers.push(
                session
                    .declare_publisher(rmw::data_key(opts.domain, topic.name, topic.ty))
                    .congestion_control(CongestionControl::Drop)
                    .priority(Priority::Data)
                    .wait()
                    .map_err(e)?,
            );
            gids.push(rmw::gid(&token));
            tokens.push(
                session
                    .liveliness()
                    .declare_token(token)
                    .wait()
                    .map_err(e)?,
            );
        }
        let goal = session
            .declare_subscriber(rmw::data_key(opts.domain, GOAL.name, GOAL.ty))
            .wait()
            .map_err(e)?;
        let goal_token = node.endpoint_token(
            PUBLISHED.len() as u32 + 1,
            EntityKind::Subscription,
            GOAL.name,
            GOAL.ty,
            Qos::keep_last(GOAL.depth),
        );
        tokens.push(
            session
                .liveliness()
                .declare_token(goal_token)
                .wait()
                .map_err(e)?,
        );
        let sequences = PUBLISHED.iter().map(|_| AtomicI64::new(0)).collect();
        // As many steps as the bus's own samples queue (a second at 16x real time).
        let outbox = Outbox::start("skyhaul-ros2", publishers, Some(4 * 320 * PUBLISHED.len()))
            .map_err(|e| format!("a sender thread: {e}"))?;
        Ok(RosNode {
            node,
            outbox,
            gids,
            sequences,
            _tokens: tokens,
            goal,
            geometry: SceneGeometry::of(scenario),
            clock: Mutex::new(LogClock::new(scenario)),
        })
    }

    /// The node as the graph sees it.
    pub fn node(&self) -> &NodeName {
        &self.node
    }

    /// Counts a step (every step, published or not, so stamps stay the recording's) and
    /// returns its stamp: the log time at its end.
    pub fn count_step(&self, step: u64) -> u64 {
        self.clock
            .lock()
            .map(|mut c| {
                c.stepped(step);
                c.now_ns()
            })
            .unwrap_or(0)
    }

    /// An episode started (`true`) or ended (`false`).
    pub fn count_episode(&self, started: bool) {
        if let Ok(mut c) = self.clock.lock() {
            if started {
                c.start_episode();
            } else {
                c.end_episode();
            }
        }
    }

    /// Queues one step's messages, stamped `stamp_ns` (from [`RosNode::count_step`]).
    pub fn publish(
        &self,
        stamp_ns: u64,
        state: &StateMsg,
        metrics: &MetricsMsg,
        reward: &RewardMsg,
    ) {
        let step = step_messages(&self.geometry, stamp_ns, state, metrics, reward);
        // The source timestamp is the wall clock's, as rmw_zenoh's is: when the sample left.
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let messages: Vec<(usize, Vec<u8>, Option<Attachment>)> = step
            .all()
            .into_iter()
            .map(|(topic, data)| {
                let k = PUBLISHED
                    .iter()
                    .position(|t| *t == topic)
                    .expect("a published topic");
                let sequence = self.sequences[k].fetch_add(1, Ordering::Relaxed) + 1;
                let attachment = rmw::attachment(sequence, now_ns, &self.gids[k]);
                (k, data.to_vec(), Some(attachment))
            })
            .collect();
        self.outbox.send_attached(messages);
    }

    /// Goals received on `/skyhaul/goal` since the last call: a position in `world`, or why not.
    pub fn poll_goals(&self) -> Vec<Result<[f64; 3], String>> {
        let mut out = Vec::new();
        while let Ok(Some(sample)) = self.goal.try_recv() {
            let payload = sample.payload().to_bytes();
            out.push(
                crate::ros2::messages::goal_from_pose(&payload)
                    .map_err(|e| e.to_string())
                    .and_then(|(frame, position)| {
                        if frame.is_empty() || frame == crate::ros2::messages::WORLD_FRAME {
                            Ok(position)
                        } else {
                            Err(format!(
                                "the goal is in frame `{frame}`: send it in `world`"
                            ))
                        }
                    }),
            );
        }
        out
    }

    /// Puts what is queued (at most half a second) and undeclares the node.
    pub fn close(mut self) {
        self.outbox.close(std::time::Duration::from_millis(500));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_domain_comes_from_the_flag_then_the_environment() {
        assert_eq!(domain_from(None, None), Ok(0));
        assert_eq!(domain_from(None, Some("7")), Ok(7));
        assert_eq!(domain_from(Some(3), Some("7")), Ok(3));
        assert_eq!(domain_from(None, Some(" ")), Ok(0));
        assert!(domain_from(None, Some("x"))
            .unwrap_err()
            .contains("ROS_DOMAIN_ID"));
        assert!(domain_from(Some(233), None)
            .unwrap_err()
            .contains("out of range"));
        assert_eq!(node_name("default-123"), "skyhaul_default_123");
    }
}
