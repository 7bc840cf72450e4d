"""Object storage on loopback for the tests: moto's S3 server (``ThreadedMotoServer``) on 127.0.0.1,
with an environment of dummy AWS credentials that keeps boto away from this machine's profiles and
from the EC2 metadata service."""
from __future__ import annotations

import contextlib
from pathlib import Path


def aws_test_env(home: Path) -> dict[str, str]:
    """Dummy keys; config and credentials files under ``home`` (absent unless a test writes them)."""
    return {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
            "AWS_DEFAULT_REGION": "us-east-1", "AWS_EC2_METADATA_DISABLED": "true",
            "AWS_CONFIG_FILE": str(home / "config"), "AWS_SHARED_CREDENTIALS_FILE": str(home / "credentials")}


AWS_UNSET = ("AWS_PROFILE", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3")


@contextlib.contextmanager
def moto_server(reset: bool = True):
    """An S3-compatible server on 127.0.0.1 (a free port), stopped on exit; yields its URL.
    moto keeps its buckets per process, shared by every server of the process: ``reset`` empties
    them first (False: a second server beside one whose buckets are still in use)."""
    import urllib.request

    from moto.server import ThreadedMotoServer
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        assert host == "127.0.0.1"
        url = f"http://{host}:{port}"
        if reset:
            urllib.request.urlopen(urllib.request.Request(f"{url}/moto-api/reset", method="POST")).close()
        yield url
    finally:
        server.stop()
