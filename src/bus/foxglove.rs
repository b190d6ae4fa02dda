//! A live session on a Foxglove WebSocket (`--foxglove [ADDR]`, the `foxglove` crate's server,
//! which negotiates the protocol as `foxglove.sdk.v1`, the name the crate gives what was first
//! published as `foxglove.websocket.v1`): the channels a recording has — `/tf`, `/scene`, `/points` in
//! protobuf and the `/skyhaul/…` JSON topics with their schemas — carrying the messages the
//! recording gets (the same [`MessageStream`]), stamped with simulated time, which the server
//! also broadcasts as its clock. Foxglove's app connects to `ws://127.0.0.1:8765`. Logging only
//! queues (a slow client loses messages, the flight never waits).

use crate::episode::{EpisodeSummary, StepReport};
use crate::record::messages::EpisodeEventMsg;
use crate::record::schema::ALL_TOPICS;
use crate::record::stream::{Message, MessageStream};
use crate::sim::state::TeamState;
use foxglove::websocket::Capability;
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Where `--foxglove` listens unless told.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// Checks a `--foxglove` address (`host:port`): on this machine only, unless `insecure`
/// (Foxglove's WebSocket has no authentication).
pub fn check_address(address: &str, insecure: bool) -> Result<(String, u16), String> {
    let (host, port) = address.rsplit_once(':').ok_or_else(|| {
        format!("--foxglove {address}: expected HOST:PORT (e.g. {DEFAULT_ADDRESS})")
    })?;
    let port: u16 = port
        .parse()
        .map_err(|_| format!("--foxglove {address}: `{port}` is not a port"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let local = host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback());
    if !local && !insecure {
        return Err(format!(
            "--foxglove {address} listens beyond this machine, and Foxglove's WebSocket has no \
             authentication: keep it on 127.0.0.1 and forward it (ssh -L 8765:127.0.0.1:8765 \
             HOST), or say --insecure"
        ));
    }
    Ok((host.to_string(), port))
}

/// The live Foxglove server of a session.
pub struct FoxgloveLive {
    /// Taken when it stops (on [`FoxgloveLive::close`] or drop).
    server: Option<foxglove::WebSocketServerHandle>,
    /// The server holds its context weakly: it lives as long as this does.
    _context: Arc<Context>,
    channels: HashMap<&'static str, Arc<RawChannel>>,
    stream: Mutex<MessageStream>,
    address: String,
}

impl FoxgloveLive {
    /// Starts the server on `host:port` (port 0: a free one) for a session of `scenario`.
    pub fn start(
        host: &str,
        port: u16,
        scenario: &crate::scenario::Scenario,
        session_name: &str,
    ) -> Result<FoxgloveLive, String> {
        let ctx = Context::new();
        let mut channels = HashMap::new();
        for topic in ALL_TOPICS {
            let (schema_encoding, schema_data, message_encoding) = topic.channel_schema();
            let channel = ChannelBuilder::new(topic.name)
                .message_encoding(message_encoding)
                .schema(Schema::new(topic.schema_name, schema_encoding, schema_data))
                .context(&ctx)
                .build_raw()
                .map_err(|e| format!("foxglove channel {}: {e}", topic.name))?;
            channels.insert(topic.name, channel);
        }
        let server = WebSocketServer::new()
            .name(format!("skyhaul {session_name}"))
            .bind(host, port)
            .capabilities([Capability::Time])
            .context(&ctx)
            .start_blocking()
            .map_err(|e| format!("--foxglove {host}:{port}: {e}"))?;
        let address = format!("ws://{host}:{}", server.port());
        Ok(FoxgloveLive {
            server: Some(server),
            _context: ctx,
            channels,
            stream: Mutex::new(MessageStream::new(scenario)),
            address,
        })
    }

    /// Where Foxglove's app connects (`ws://host:port`).
    pub fn address(&self) -> &str {
        &self.address
    }

    fn log(&self, messages: Vec<Message>) {
        let mut latest = None;
        for m in messages {
            if let Some(channel) = self.channels.get(m.topic.name) {
                channel.log_with_meta(
                    &m.data,
                    PartialMetadata {
                        log_time: Some(m.log_time_ns),
                    },
                );
            }
            latest = Some(latest.map_or(m.log_time_ns, |t: u64| t.max(m.log_time_ns)));
        }
        if let (Some(t), Some(server)) = (latest, &self.server) {
            server.broadcast_time(t);
        }
    }

    /// An episode's start.
    pub fn episode_start(&self, msg: &EpisodeEventMsg, state: &TeamState) {
        let messages = match self.stream.lock() {
            Ok(mut s) => s.episode_start(msg, state),
            Err(_) => return,
        };
        self.log(messages);
    }

    /// One control step (`sources[i]`: where `r.inputs[i]` came from); with no client
    /// subscribed, only counted.
    pub fn step(&self, episode: u64, r: &StepReport, sources: &[String]) {
        let listened = self.channels.values().any(|c| c.has_sinks());
        let messages = match self.stream.lock() {
            Ok(mut s) if listened => s.step(episode, r, sources),
            Ok(mut s) => {
                s.skip_step(r);
                return;
            }
            Err(_) => return,
        };
        self.log(messages);
    }

    /// An episode's end.
    pub fn episode_end(&self, summary: &EpisodeSummary) {
        let messages = match self.stream.lock() {
            Ok(mut s) => s.episode_end(summary),
            Err(_) => return,
        };
        self.log(messages);
    }

    /// Stops the server (its clients are disconnected); dropping it does the same.
    pub fn close(self) {}
}

impl Drop for FoxgloveLive {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_server_stays_on_loopback_unless_told() {
        assert_eq!(
            check_address("127.0.0.1:8765", false),
            Ok(("127.0.0.1".into(), 8765))
        );
        assert_eq!(check_address("[::1]:9000", false), Ok(("::1".into(), 9000)));
        assert!(check_address("localhost:0", false).is_ok());
        let refused = check_address("0.0.0.0:8765", false).unwrap_err();
        assert!(refused.contains("--insecure"), "{refused}");
        assert!(check_address("0.0.0.0:8765", true).is_ok());
        assert!(check_address("8765", false)
            .unwrap_err()
            .contains("HOST:PORT"));
        assert!(check_address("127.0.0.1:http", false).is_err());
    }
}
