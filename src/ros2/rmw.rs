//! rmw_zenoh's wire conventions (ros2/rmw_zenoh `docs/design.md`, Jazzy): the key a topic's
//! data goes on, the liveliness tokens that make a node and its publishers and subscriptions
//! appear in the ROS graph, the QoS string inside them, and the attachment each sample carries.

use super::types::{dds_type_name, MessageType};
use sha2::{Digest, Sha256};

/// A ROS name mangled into one key chunk: `/` becomes `%` (the root namespace is `%`).
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// The key a topic's samples go on: `<domain>/<topic without its leading />/<dds type>/<hash>`.
pub fn data_key(domain: u32, topic: &str, ty: MessageType) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_start_matches('/'),
        dds_type_name(ty),
        ty.hash
    )
}

/// Quality of service as rmw_zenoh writes it in a token:
/// `reliability:durability:history,depth:deadline:lifespan:liveliness`, each left empty at its
/// default (reliable, volatile, keep last, infinite, automatic) — only the depth is always
/// there. skyhaul offers only the defaults, with a depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Keep-last history depth.
    pub depth: u32,
}

impl Qos {
    /// Reliable, volatile, keep the last `depth`.
    pub fn keep_last(depth: u32) -> Qos {
        Qos { depth }
    }

    /// The token's QoS chunk.
    pub fn to_key(&self) -> String {
        format!("::,{}:,:,:,,", self.depth)
    }
}

/// What kind of entity a token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// A node (`NN`).
    Node,
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// A node as the graph sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeName {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session's id, as Zenoh prints it.
    pub zid: String,
    /// The node's id within the session.
    pub node_id: u32,
    /// Its namespace (`/` for the root).
    pub namespace: String,
    /// Its name.
    pub name: String,
}

impl NodeName {
    fn prefix(&self, entity_id: u32, kind: EntityKind) -> String {
        // The enclave is the root one, `/`, mangled to `%`.
        format!(
            "@ros2_lv/{}/{}/{}/{entity_id}/{}/%/{}/{}",
            self.domain,
            self.zid,
            self.node_id,
            kind.code(),
            mangle(self.namespace.trim_end_matches('/')),
            self.name
        )
    }

    /// The node's token: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/<namespace>/<name>`.
    pub fn node_token(&self) -> String {
        self.prefix(self.node_id, EntityKind::Node)
    }

    /// A publisher's or subscription's token: the node's chunks, then
    /// `<mangled topic>/<dds type>/<hash>/<qos>`.
    pub fn endpoint_token(
        &self,
        entity_id: u32,
        kind: EntityKind,
        topic: &str,
        ty: MessageType,
        qos: Qos,
    ) -> String {
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity_id, kind),
            mangle(topic),
            dds_type_name(ty),
            ty.hash,
            qos.to_key()
        )
    }
}

/// A publisher's GID: the first 16 bytes of the SHA-256 of its liveliness token (unique per
/// publisher and stable for a session, which is all a subscriber uses it for).
pub fn gid(token: &str) -> [u8; 16] {
    let digest = Sha256::digest(token.as_bytes());
    digest[..16].try_into().expect("16 of 32 bytes")
}

/// The attachment of each sample: the sequence number (from 1) and the source timestamp (ns),
/// as i64 little endian, then the GID as a 16-byte sequence (its length, 16, as one byte).
pub fn attachment(sequence: i64, source_timestamp_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&sequence.to_le_bytes());
    a[8..16].copy_from_slice(&source_timestamp_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The design document's examples: a `listener` node's subscription to `/chatter`.
    const STRING: MessageType = MessageType {
        name: "std_msgs/msg/String",
        hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    };

    fn listener() -> NodeName {
        NodeName {
            domain: 0,
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            namespace: "/".into(),
            name: "listener".into(),
        }
    }

    #[test]
    fn keys_and_tokens_are_the_design_documents() {
        assert_eq!(
            data_key(0, "/chatter", STRING),
            "0/chatter/std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(
            listener().node_token(),
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        assert_eq!(
            listener().endpoint_token(
                10,
                EntityKind::Subscription,
                "/chatter",
                STRING,
                Qos::keep_last(10)
            ),
            "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/\
             std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
        );
    }

    #[test]
    fn names_are_mangled_and_domains_kept() {
        let node = NodeName {
            domain: 42,
            namespace: "/fleet/a/".into(),
            name: "skyhaul".into(),
            ..listener()
        };
        let token = node.endpoint_token(
            3,
            EntityKind::Publisher,
            "/skyhaul/payload/pose",
            super::super::types::POSE_STAMPED,
            Qos::keep_last(10),
        );
        assert!(
            token.starts_with(
                "@ros2_lv/42/aac3178e146ba6f1fc6e6a4085e77f21/0/3/MP/%/%fleet%a/skyhaul/\
                 %skyhaul%payload%pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_"
            ),
            "{token}"
        );
        assert_eq!(
            data_key(
                42,
                "/skyhaul/payload/pose",
                super::super::types::POSE_STAMPED
            )
            .split('/')
            .take(4)
            .collect::<Vec<_>>(),
            ["42", "skyhaul", "payload", "pose"]
        );
        assert_eq!(Qos::keep_last(100).to_key(), "::,100:,:,:,,");
    }

    #[test]
    fn the_attachment_is_sequence_timestamp_and_gid() {
        let gid = gid("@ros2_lv/0/z/0/1/MP/%/%/n/%t/x/RIHS01_0/::,10:,:,:,,");
        let a = attachment(1, 1_700_000_000_123_456_789, &gid);
        assert_eq!(a.len(), 33);
        assert_eq!(&a[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(
            i64::from_le_bytes(a[8..16].try_into().unwrap()),
            1_700_000_000_123_456_789
        );
        assert_eq!(a[16], 0x10);
        assert_eq!(&a[17..], &gid);
        assert_ne!(
            gid,
            super::gid("@ros2_lv/0/z/0/2/MP/%/%/n/%t/x/RIHS01_0/::,10:,:,:,,")
        );
    }
}
