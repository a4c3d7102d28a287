//! The live view: the recording's own messages served while the run goes, over the Foxglove
//! WebSocket protocol, with the `foxglove` crate's server.
//!
//! **The protocol's name.** The crate (0.30) negotiates the protocol as `foxglove.sdk.v1`, the
//! current name of `foxglove.websocket.v1` (the same messages; Foxglove renamed it with its SDK),
//! and no longer accepts the old name in the handshake: a viewer must offer `foxglove.sdk.v1`,
//! as the Foxglove app does; one that offers only `foxglove.websocket.v1` (older Foxglove
//! Studio, Lichtblick before its sdk.v1 support, `@foxglove/ws-protocol`'s default) is refused
//! with HTTP 400.
//!
//! **One stream.** The view is no second encoder of the topics: the recording's thread offers
//! each message it writes to the file, the same bytes under the same schema, to the channel of
//! the same topic here ([`View::offer`]). A viewer sees what the file holds, from the moment it
//! subscribes (a viewer that connects late has not missed the file: it is on disk).
//!
//! **A slow viewer never slows the loop.** The loop hands its values to the recording's queue
//! whatever the view does; the recording's thread hands a message to the server without waiting
//! (the crate queues it for each subscribed client, [`BACKLOG`] messages at most, and a client
//! whose queue is full has its oldest message dropped: bounded memory, no back-pressure on the
//! writer), and copies nothing for a topic no client subscribes to. The crate's per-client
//! queue does not say how many it dropped (it logs `outbox for client ... full` at most once
//! every 30 s, shown by `HARVESTER_LOG=foxglove=info`): what is counted here is what the view
//! offered to subscribed channels, said at the end of the run with the clients served.
//!
//! **Loopback by default** ([`DEFAULT_BIND`]): the protocol has no authentication, and the view
//! shows the camera. A wider bind is the operator's choice, with a warning on stderr.

use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer,
    WebSocketServerHandle,
};
use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;

/// Where the view listens unless told otherwise: the Foxglove app's default port, loopback only.
pub const DEFAULT_BIND: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 8765);
/// Messages the server queues for one client before it drops that client's oldest: about a
/// second of a run's messages (the arm's state alone is 250 a second at 125 Hz, an image pair two
/// messages of about 1.5 MB), so that a stalled client holds a few MB, and some hundreds at worst.
pub const BACKLOG: usize = 128;
/// How long the end of a run waits for the clients to be told goodbye: a viewer that reads gets
/// its close within milliseconds on loopback; a stalled one never reads it, and its connection is
/// then aborted. Short, since the whole wait adds to a run with a stalled viewer (a second here
/// was 16 % of a 7 s `sim`, `scripts/bench_view.sh`).
const SHUTDOWN_WAIT: Duration = Duration::from_millis(100);

/// One channel of the view: a topic of the recording, its encoding and schema.
pub struct ChannelSpec {
    /// The recording's channel id, by which the writer offers its messages.
    pub id: u16,
    pub topic: &'static str,
    pub message_encoding: &'static str,
    pub schema: Schema,
}

/// The server, its channels and its own runtime (one worker thread: the server's tasks never
/// share the loop's thread or its runtime).
pub(super) struct View {
    runtime: Option<tokio::runtime::Runtime>,
    server: Option<WebSocketServerHandle>,
    addr: SocketAddr,
    channels: BTreeMap<u16, Arc<RawChannel>>,
    /// The channels' and the server's context (they hold it weakly).
    _context: Arc<Context>,
    /// Messages handed to the server for at least one subscribed client.
    offered: u64,
}

impl View {
    /// Advertises the channels and starts listening on `bind` (port 0: one the OS picks).
    pub(super) fn start(bind: SocketAddr, specs: Vec<ChannelSpec>) -> Result<Self, String> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live-view")
            .enable_all()
            .build()
            .map_err(|e| format!("live view: cannot start its runtime: {e}"))?;
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for spec in specs {
            let channel = ChannelBuilder::new(spec.topic)
                .message_encoding(spec.message_encoding)
                .schema(spec.schema)
                .context(&context)
                .build_raw()
                .map_err(|e| format!("live view: channel {}: {e}", spec.topic))?;
            channels.insert(spec.id, channel);
        }
        let server = runtime
            .block_on(
                WebSocketServer::new()
                    .name(format!("harvester {}", env!("CARGO_PKG_VERSION")))
                    .bind(bind.ip().to_string(), bind.port())
                    .message_backlog_size(BACKLOG)
                    .context(&context)
                    .start(),
            )
            .map_err(|e| format!("live view: cannot listen on {bind}: {e}"))?;
        let addr = SocketAddr::new(bind.ip(), server.port());
        if !addr.ip().is_loopback() {
            tracing::warn!(
                "the live view listens on {addr}, beyond this host: whoever reaches that port \
                 sees the cameras and the run (the protocol has no authentication)"
            );
        }
        tracing::info!("live view on ws://{addr} (foxglove.sdk.v1)");
        Ok(Self {
            runtime: Some(runtime),
            server: Some(server),
            addr,
            channels,
            _context: context,
            offered: 0,
        })
    }

    pub(super) fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A message as written to the recording: to every client subscribed to its topic, now.
    pub(super) fn offer(&mut self, channel: u16, log_time: u64, data: &[u8]) {
        if let Some(c) = self.channels.get(&channel).filter(|c| c.has_sinks()) {
            c.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time),
                },
            );
            self.offered += 1;
        }
    }

    /// Closes the clients' connections and the server: [`SHUTDOWN_WAIT`] at most for the goodbyes,
    /// as long again at most for the runtime's aborted tasks.
    pub(super) fn stop(&mut self) {
        let Some(server) = self.server.take() else {
            return;
        };
        let clients = server.client_count();
        if let Some(runtime) = self.runtime.take() {
            let shutdown = server.stop();
            runtime.block_on(async {
                let _ = tokio::time::timeout(SHUTDOWN_WAIT, shutdown.wait()).await;
            });
            runtime.shutdown_timeout(SHUTDOWN_WAIT);
        }
        tracing::info!(
            "live view closed: {} messages handed to subscribed clients, {clients} still \
             connected at the end",
            self.offered
        );
    }
}

impl Drop for View {
    fn drop(&mut self) {
        self.stop();
    }
}
