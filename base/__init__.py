"""usv-base: the shore-side base station (docs/base-station.md).

A fleet member with no authority over safety: it listens to the boats' states, events and
answers on the fleet's Zenoh network, serves a web page and an HTTP/WebSocket API, and publishes
mission documents and fleet commands that every boat checks with its own rules. The boats never
depend on it.

- `fleet_file`: the fleet file as the base needs it (`BaseFleet`);
- `fleet_view`: the fleet as the base sees it, pure (decoded inputs, fleet time passed in);
- `api`: the operator's requests (mission, command, plan import) checked with the boats' rules,
  pure;
- `zenoh_link`: the Zenoh adapter (bounded queues, publishers);
- `server`: the aiohttp application (page, API, WebSocket);
- `cli`: `usv-base`.
"""
