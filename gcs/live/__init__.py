"""The live side (real sockets, real clocks): the centralised supervisor, the operator console
and the child processes a run starts. Nothing of the pure core lives here."""
