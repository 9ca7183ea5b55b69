"""MAVLink links to vehicles: frames, transport, protocol, tlogs (the bridge's I/O edge)."""
