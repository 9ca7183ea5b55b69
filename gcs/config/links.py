"""Link addresses (``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``tcp:HOST:PORT``), checked where
the configuration is read and where a link opens."""

from __future__ import annotations

from gcs.errors import InputError, expected


def parse_url(url: str) -> tuple[str, str, int]:
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcp"):
        raise InputError(expected("link url", "udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT", url))
    try:
        port = int(parts[2])
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise InputError(expected("link url", "a port number 0..65535", url))
    if parts[0] == "udpin" and port == 14550:
        raise InputError(
            f"link url: expected a port other than 14550 (QGroundControl's) to listen on, got {url!r}"
        )
    return parts[0], parts[1], port
