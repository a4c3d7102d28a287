# Live view tests (tests/tests/live_view.rs): Node.js and the npm packages of the independent
# Foxglove WebSocket client (scripts/view_client: @foxglove/ws-protocol, ws, protobufjs), pinned
# in its package-lock.json.
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    apt-get install -y -qq nodejs npm >/dev/null
fi
_view_client="$(dirname "${BASH_SOURCE[0]}")/../view_client"
if [ ! -d "$_view_client/node_modules/@foxglove/ws-protocol" ]; then
    (cd "$_view_client" && npm ci --no-audit --no-fund --silent >/dev/null)
fi
unset _view_client
