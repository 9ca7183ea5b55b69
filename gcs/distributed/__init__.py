"""The distributed side: each agent's own controller (``agent``) and the supervisor that only
publishes the mission and watches (``supervisor``), over Zenoh."""
