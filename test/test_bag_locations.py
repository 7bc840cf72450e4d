"""Bags from anywhere fsspec reads (issue 11): local folders, globs and file:// URLs by the folder
rule of ``ledyn_ros.bags.locations``; S3 against a real S3-compatible server on loopback (moto's
server mode) and GCS against gcp-storage-emulator on loopback, both started and stopped here.
The tables of bags read from object storage are byte-identical to the same bags read locally; MCAP
is read in place with random access to its chunks; SQLite3 and ROS 1 bags come through a temporary
copy that is removed. Every connection this file makes goes to loopback (an audit hook sees each
one), with dummy AWS credentials and the EC2 metadata service disabled."""
from __future__ import annotations

import contextlib
import io
import ipaddress
import json
import os
import pickle
import sys
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import robot_bags as rb
from object_storage import AWS_UNSET, aws_test_env, moto_server
from ledyn_ros.analysis import cli
from ledyn_ros.bags.locations import BagRef, expand_bags, parse_storage_options
from ledyn_ros.bags.reader import BagError
from ledyn_ros.bags.sources import open_bag
from ledyn_ros.dynamics import load_model, split_torques

# gcsfs's default class asks a gRPC control plane for each bucket's layout (60 s timeouts against an
# emulator, which has none); the plain GCSFileSystem is what an emulator serves. Set before gcsfs is
# imported (fsspec imports it on the first gs:// URL).
os.environ["GCSFS_EXPERIMENTAL_ZB_HNS_SUPPORT"] = "false"

MODEL = load_model("puma560")

# ---- every connection goes to loopback ------------------------------------------------------------
SEEN: list[tuple[str, object]] = []
_WATCH = threading.Event()


def _audit(event, args):
    if not _WATCH.is_set():
        return
    if event == "socket.connect":
        addr = args[1]
        if isinstance(addr, tuple):
            SEEN.append(("connect", addr[0]))
    elif event == "socket.getaddrinfo":
        SEEN.append(("getaddrinfo", args[0]))


sys.addaudithook(_audit)


def is_loopback(host) -> bool:
    if isinstance(host, bytes):
        host = host.decode()
    if host in ("localhost", None):
        return True
    try:
        return ipaddress.ip_address(str(host).split("%")[0]).is_loopback
    except ValueError:
        return False


@pytest.fixture
def loopback_only():
    """Records every socket.connect / getaddrinfo of the test; fails it if one is not loopback,
    and if there was none at all (the test would not have reached its server)."""
    start = len(SEEN)
    _WATCH.set()
    try:
        yield
    finally:
        _WATCH.clear()
    seen = SEEN[start:]
    assert any(kind == "connect" for kind, _ in seen), "no connection seen: the server was never reached"
    elsewhere = sorted({str(h) for _, h in seen if not is_loopback(h)})
    assert not elsewhere, f"requests left loopback: {elsewhere}"


def test_the_audit_hook_sees_a_connection_elsewhere():
    """Control: the hook records an attempt to a non-loopback address (refused at once: the
    address is in TEST-NET-1 and the socket is never let wait)."""
    import socket
    start = len(SEEN)
    _WATCH.set()
    try:
        s = socket.socket()
        s.setblocking(False)
        with contextlib.suppress(OSError):
            s.connect(("192.0.2.1", 9))
        s.close()
    finally:
        _WATCH.clear()
    assert ("connect", "192.0.2.1") in SEEN[start:]
    assert not is_loopback("192.0.2.1") and is_loopback("127.0.0.1") and is_loopback("::1")


# ---- the bags -----------------------------------------------------------------------------------
def recorded_run(folder: Path, n: int = 1200) -> Path:
    """A run as the node records it (split outputs, several chunks), load 0 then 1 kg."""
    from ledyn_ros.ros.recording import BagRecorder
    from synthetic_run import record_split_run
    rng = np.random.default_rng(11)
    rec = BagRecorder(str(folder), prefix="run", chunk_size=8192)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "paper",
                                   "state_source": "reference", "joint_names": ",".join(MODEL.joint_names)})
    q = rng.uniform(-1.5, 1.5, (n, 6))
    qd = rng.uniform(-2.0, 2.0, (n, 6))
    qdd = rng.uniform(-2.0, 2.0, (n, 6))
    loads = np.where(np.arange(n) < n // 2, 0.0, 1.0)
    parts = [split_torques(MODEL.with_payload(1.0, payload_model="paper") if load else MODEL, q[sl], qd[sl], qdd[sl])
             for load, sl in ((0.0, slice(0, n // 2)), (1.0, slice(n // 2, n)))]
    s = type(parts[0])(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("inertial", "coriolis", "gravity", "total")))
    record_split_run(rec, MODEL.joint_names, 2_000_000_000 + np.arange(n) * 1_000_000, q, qd, qdd, s,
                     loads=loads, state_source="reference")
    assert rec.close(), rec.error
    return Path(rec.path)


def robot_bag(path: Path, storage: str, seconds: float = 2.0) -> Path:
    t, q, qd, qdd = rb.sinusoid(6, int(seconds * 250), 250.0)
    effort = split_torques(MODEL.with_payload(1.0, com=(0, 0, 0.05), payload_model="rigid_body"), q, qd, qdd).total
    path.parent.mkdir(parents=True, exist_ok=True)
    return rb.write_bag(path, storage, rb.joint_states_messages(storage, MODEL.joint_names, t, q, qd, effort))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    """A fleet's folder: robot1/ a node-recorded run and a robot's MCAP bag, robot2/ a SQLite3 bag
    and a ROS 1 bag, and a file that is no bag."""
    root = tmp_path_factory.mktemp("fleet") / "fleet"
    recorded_run(root / "robot1")
    robot_bag(root / "robot1" / "arm_mcap", "mcap")
    robot_bag(root / "robot2" / "arm_db3", "sqlite3")
    robot_bag(root / "robot2" / "old.bag", "ros1")
    (root / "robot2" / "notes.txt").write_text("not a bag\n")
    return root


def tables(argv: list[str], out: Path, capsys) -> tuple[int, str, str]:
    rc = cli.main([*argv, "--model", "puma560", "--no-progress", "--no-figures", "--out", str(out)])
    o = capsys.readouterr()
    return rc, o.out, o.err


def same_tables(local: Path, remote: Path, local_root: str, remote_root: str) -> list[str]:
    """Every file of the two --out folders byte-identical (tables.md once the bags' locations are
    written alike); returns the files compared."""
    names = sorted(p.name for p in local.iterdir())
    assert names == sorted(p.name for p in remote.iterdir())
    assert any(n.startswith("binned_") for n in names) and any(n.startswith("effort_") for n in names), names
    for name in names:
        a, b = (local / name).read_bytes(), (remote / name).read_bytes()
        if name == "tables.md":
            a = a.replace(local_root.encode(), remote_root.encode())
        assert a == b, name
    return names


# ---- --storage-options --------------------------------------------------------------------------
def test_storage_options_are_parsed_and_bad_items_named():
    assert parse_storage_options(["endpoint_url=http://127.0.0.1:5000", "anon=true", "retries=3",
                                  "ratio=0.5", "profile=fleet", "token=none",
                                  "client_kwargs.region_name=eu-west-1"]) == {
        "endpoint_url": "http://127.0.0.1:5000", "anon": True, "retries": 3, "ratio": 0.5,
        "profile": "fleet", "token": None, "client_kwargs": {"region_name": "eu-west-1"}}
    assert parse_storage_options(["anon=False", "key=a=b"]) == {"anon": False, "key": "a=b"}
    for bad, why in (("anon", "expected key=value"), ("=1", "expected key=value"),
                     ("a..b=1", "expected key=value"), ("x=1 x=2", None)):
        with pytest.raises(ValueError, match=why or "given twice"):
            parse_storage_options(bad.split(" "))
    with pytest.raises(ValueError, match="'a.b=2'.*already set"):
        parse_storage_options(["a=1", "a.b=2"])


def test_storage_errors_in_one_line():
    from ledyn_ros.bags.locations import describe
    from gcsfs.retry import HttpError
    assert describe(PermissionError("Forbidden")) == "access denied: Forbidden"        # s3fs's 403
    assert describe(OSError("Forbidden: fleet/x.mcap\nno")) == "access denied: Forbidden: fleet/x.mcap no"  # gcsfs
    assert describe(HttpError({"code": 401, "message": "Invalid Credentials"})).startswith("access denied")
    assert describe(FileNotFoundError("fleet/x")) == "not found: fleet/x"
    assert describe(ValueError("x" * 1000)) == "ValueError: " + "x" * 300 + "..."


def test_cli_refuses_a_bad_storage_option(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bags", "--storage-options", "anon"])
    assert e.value.code == 2 and "--storage-options 'anon': expected key=value" in capsys.readouterr().err


# ---- local: the folder rule, globs, file:// --------------------------------------------------------
def test_a_folder_of_bags_is_every_bag_in_it_at_any_depth(fleet):
    refs = expand_bags([fleet])
    rel = [Path(r.url).relative_to(fleet).as_posix() for r in refs]
    run = next(p for p in (fleet / "robot1").iterdir() if p.name.startswith("run_")).name
    assert rel == sorted([f"robot1/{run}", "robot1/arm_mcap", "robot2/arm_db3", "robot2/old.bag"])
    by = {Path(r.url).name: r for r in refs}
    assert [by[k].storage for k in ("arm_mcap", "arm_db3", "old.bag", run)] == ["mcap", "sqlite3", "ros1", "mcap"]
    assert by["arm_mcap"].data_url == str(fleet / "robot1" / "arm_mcap" / "arm_mcap.mcap")
    assert by["arm_mcap"].size == sum(f.stat().st_size for f in (fleet / "robot1" / "arm_mcap").iterdir())
    assert by["old.bag"].size == by["old.bag"].data_size == (fleet / "robot2" / "old.bag").stat().st_size
    # a bag folder is one bag: given itself, or a file in it that is not its data, nothing changes
    assert [r.url for r in expand_bags([fleet / "robot1" / "arm_mcap"])] == [by["arm_mcap"].url]
    # deterministic: the same list whatever the order or repeats of the arguments
    again = expand_bags([fleet / "robot2", fleet / "robot1", fleet, f"file://{fleet}/robot2/old.bag"])
    assert [r.url for r in again] == [r.url for r in refs]
    # a BagRef pickles (for a Dask worker) and reads the same after
    ref = pickle.loads(pickle.dumps(by["arm_db3"]))
    assert ref == by["arm_db3"] and isinstance(ref, BagRef)
    assert sum(1 for _ in open_bag(ref).messages()) == 500


def test_the_folder_rule_on_rosbag2_names_and_loose_files(tmp_path):
    # a killed recorder's folder: no metadata.yaml, its data file named after it -> one bag
    killed = tmp_path / "loose" / "ledyn_20261220_093000"
    killed.mkdir(parents=True)
    data = robot_bag(tmp_path / "src", "mcap") / "src.mcap"
    (killed / "ledyn_20261220_093000_0.mcap").write_bytes(data.read_bytes())
    # loose .mcap files in a folder that is no bag: each is a bag
    (tmp_path / "loose" / "a.mcap").write_bytes(data.read_bytes())
    (tmp_path / "loose" / "b.mcap").write_bytes(data.read_bytes())
    refs = expand_bags([tmp_path / "loose"])
    assert [Path(r.url).name for r in refs] == ["a.mcap", "b.mcap", killed.name]
    assert all(r.storage == "mcap" for r in refs)
    assert refs[2].data_url == str(killed / "ledyn_20261220_093000_0.mcap")
    # bags of the same name in different folders get the folder in their short name
    for robot in ("r1", "r2"):
        robot_bag(tmp_path / "same" / robot / "run", "mcap", seconds=0.2)
    assert [r.name for r in expand_bags([tmp_path / "same"])] == ["r1_run", "r2_run"]


def test_the_folder_rule_on_a_large_listing():
    """The rule over a bucket listing alone (no request: every bag folder's storage is plain from
    its file names): 3000 bag folders, a bag inside a bag (not looked at), loose files."""
    from ledyn_ros.bags import locations

    class Listing:                                   # what the rule asks of a remote filesystem
        protocol = ("s3", "s3a")

        def unstrip_protocol(self, path):
            return f"s3://{path}"
    files = {}
    for r in range(30):
        for b in range(100):
            d = f"fleet/2026/robot{r:02d}/run_{b:03d}"
            files[f"{d}/metadata.yaml"] = 100
            files[f"{d}/run_{b:03d}_0.mcap"] = 1000
    files["fleet/2026/robot00/run_000/nested/nested.mcap"] = 5      # inside a bag: part of it
    files["fleet/2026/loose.bag"] = 7
    files["fleet/2026/robot01/notes.txt"] = 1
    refs = locations._bags_in_tree(Listing(), "fleet/2026", files, {})
    assert len(refs) == 3001
    assert refs[-1].url == "s3://fleet/2026/loose.bag" and refs[-1].storage == "ros1"
    first = refs[0]
    assert first.url == "s3://fleet/2026/robot00/run_000" and first.storage == "mcap"
    assert first.data_url == "s3://fleet/2026/robot00/run_000/run_000_0.mcap" and first.size == 1100
    assert not any("nested" in r.url for r in refs)


def test_globs_and_file_urls(fleet):
    refs = expand_bags([str(fleet / "*" / "arm_*")])
    assert [Path(r.url).name for r in refs] == ["arm_mcap", "arm_db3"]
    # the files a glob matches are bags by their names: a bag folder's metadata.yaml is none
    inside = expand_bags([str(fleet / "robot1" / "arm_mcap" / "*")])
    assert [Path(r.url).name for r in inside] == ["arm_mcap.mcap"]
    with pytest.raises(BagError, match="matched 1 path.s., no bag among them"):
        expand_bags([str(fleet / "robot2" / "*.txt")])
    assert [r.name for r in expand_bags([f"file://{fleet}/robot2/*.bag"])] == ["old.bag"]
    assert expand_bags([f"file://{fleet}/robot1/arm_mcap"])[0].url == str(fleet / "robot1" / "arm_mcap")


def test_what_matches_nothing_is_an_error_naming_it(fleet, tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "notes.txt").write_text("x")
    cases = {str(tmp_path / "missing"): "no such file or folder",
             str(tmp_path / "empty"): "a folder without an .mcap or .db3 file, and no bag in it",
             str(tmp_path / "text"): "a folder without an .mcap or .db3 file, and no bag in it",
             str(fleet / "*" / "nothing*"): "nothing matched",
             str(fleet / "robot2" / "*.txt") + "x": "nothing matched"}
    for item, why in cases.items():
        with pytest.raises(BagError, match=f"^{item.replace('*', '[*]')}: {why}"):
            expand_bags([item])
    errors = []
    refs = expand_bags([*cases, fleet / "robot2" / "old.bag"], errors=errors)
    assert [r.name for r in refs] == ["old.bag"] and len(errors) == len(cases)


def test_cli_reads_a_folder_of_bags_and_goes_on_past_a_bad_argument(fleet, tmp_path, capsys):
    rc, out, err = tables([str(fleet), str(tmp_path / "missing")], tmp_path / "out", capsys)
    assert rc == 1, err                              # one argument named nothing
    assert f"ledyn_tables: {tmp_path / 'missing'}: no such file or folder" in err
    assert "Traceback" not in err
    for r in expand_bags([fleet]):
        assert f"== {r.url} ==" in out
        assert any(r.name in p.name for p in (tmp_path / "out").glob("*.csv")), r.name
    rc, out, err = tables([str(fleet)], tmp_path / "out2", capsys)
    assert rc == 0, err


# ---- S3 on loopback: moto's server --------------------------------------------------------------
@pytest.fixture(scope="module")
def aws_env(tmp_path_factory):
    """Dummy credentials only; no profile file of this machine, no EC2 metadata lookups."""
    home = tmp_path_factory.mktemp("aws")
    with pytest.MonkeyPatch.context() as mp:
        for k, v in aws_test_env(home).items():
            mp.setenv(k, v)
        for k in AWS_UNSET:
            mp.delenv(k, raising=False)
        yield home


def s3fs_for(endpoint, **kw):
    import s3fs
    return s3fs.S3FileSystem(endpoint_url=endpoint, skip_instance_cache=True, **kw)


@pytest.fixture(scope="module")
def s3(aws_env, fleet):
    """A moto server on 127.0.0.1 holding the fleet under s3://fleet/2026/."""
    with moto_server() as endpoint:
        fs = s3fs_for(endpoint)
        fs.mkdir("fleet")
        fs.put(f"{fleet}/", "fleet/2026/", recursive=True)
        fs.mkdir("empty-bucket")
        import boto3
        client = boto3.client("s3", endpoint_url=endpoint)
        client.create_bucket(Bucket="open")
        client.put_object(Bucket="open", Key="old.bag", Body=(fleet / "robot2" / "old.bag").read_bytes(),
                          ACL="public-read")
        yield endpoint


def test_s3_tables_are_byte_identical_to_the_local_bags(s3, fleet, tmp_path, capsys, loopback_only):
    rc, _, err = tables([str(fleet)], tmp_path / "local", capsys)
    assert rc == 0, err
    rc, out, err = tables(["s3://fleet/2026/", "--storage-options", f"endpoint_url={s3}"], tmp_path / "s3", capsys)
    assert rc == 0, err
    names = same_tables(tmp_path / "local", tmp_path / "s3", str(fleet), "s3://fleet/2026")
    assert "== s3://fleet/2026/robot2/old.bag ==" in out and "(complete)" in out
    assert len([n for n in names if n.startswith("effort_")]) == 3          # mcap, sqlite3, ros1 from S3


def test_s3_mcap_is_read_in_place_with_random_access_to_its_chunks(s3, fleet, loopback_only):
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk
    local = next(r for r in expand_bags([fleet / "robot1"]) if r.name.startswith("run_"))
    remote = next(r for r in expand_bags(["s3://fleet/2026/robot1/"], {"endpoint_url": s3})
                  if r.name.startswith("run_"))
    assert remote.data_url.startswith("s3://") and remote.data_size == local.data_size
    with local.open() as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4
    with remote.open() as f:                          # the summary at the end, then chunks anywhere
        assert make_reader(f).get_summary().chunk_indexes == chunks
        for ci in (chunks[-2], chunks[1], chunks[len(chunks) // 2]):
            f.seek(ci.chunk_start_offset)
            data = f.read(ci.chunk_length)
            with local.open() as g:
                g.seek(ci.chunk_start_offset)
                assert data == g.read(ci.chunk_length)
            rec = next(StreamReader(io.BytesIO(data), skip_magic=True, emit_chunks=True).records)
            assert isinstance(rec, Chunk) and rec.message_start_time == ci.message_start_time
            assert sum(1 for _ in breakup_chunk(rec)) > 0
    # the whole stream through open_bag: the same messages as the local file
    a = [(m.topic, m.log_time, m.data) for m in open_bag(local).messages()]
    b = [(m.topic, m.log_time, m.data) for m in open_bag(remote).messages()]
    assert a == b and len(a) > 1000


def test_s3_summary_only_reads_the_same_summary_in_a_few_blocks(s3, fleet, loopback_only):
    """What planning opens (``summary_only``): the summary equals the local file's, and it took
    one request per block the readers touched (the file's head, its end), each block once."""
    from ledyn_ros.bags.locations import SUMMARY_BLOCK
    from ledyn_ros.bags.reader import read_summary
    local = next(r for r in expand_bags([fleet / "robot1"]) if r.name.startswith("run_"))
    remote = next(r for r in expand_bags(["s3://fleet/2026/robot1/"], {"endpoint_url": s3})
                  if r.name.startswith("run_"))
    with local.open() as f:
        want = read_summary(f)
    with remote.open(summary_only=True) as f:
        got = read_summary(f)
        cache = f.raw.cache
    assert got == want and got is not None and len(got.chunks) >= 4
    blocks = -(-remote.data_size // SUMMARY_BLOCK)
    assert cache.name == "blockcache" and cache.miss_count <= min(blocks, 3), (cache.miss_count, blocks)
    with remote.open() as f:                          # what a task streams through: read-ahead
        assert f.raw.cache.name == "readahead"


def test_s3_sqlite3_and_ros1_come_through_a_temporary_copy_that_is_removed(s3, fleet, tmp_path, monkeypatch,
                                                                         loopback_only):
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    refs = {r.storage: r for r in expand_bags(["s3://fleet/2026/robot2/"], {"endpoint_url": s3})}
    assert set(refs) == {"sqlite3", "ros1"}
    for storage, ref in refs.items():
        stream = open_bag(ref)
        copies = list(tmp_path.glob("ledyn_bag_*"))
        assert len(copies) == 1                       # the copy exists while the stream reads
        n = sum(1 for _ in stream.messages())
        assert n == 500 and stream.report.complete and str(stream.report.path) == ref.url
        assert not copies[0].exists(), storage        # and is gone once it has been read
        with ref.local_path() as p:
            assert p.exists() and p.name == Path(ref.url).name
            if storage == "sqlite3":
                assert sorted(x.name for x in p.iterdir()) == ["arm_db3.db3", "metadata.yaml"]
        assert not p.exists()


def test_s3_errors_name_the_url_and_the_cli_goes_on(s3, fleet, tmp_path, capsys, loopback_only):
    opts = ["--storage-options", f"endpoint_url={s3}"]
    cases = {"s3://no-such-bucket/2026/": "no such bucket 'no-such-bucket'",
             "s3://fleet/2026/robot9.mcap": "no such key or prefix",
             "s3://fleet/2025/": "no such key or prefix",
             "s3://empty-bucket/": "no bag under this prefix",
             "s3://fleet/2026/*/nothing*": "nothing matched",
             "s3://fleet/2026/robot2/notes.txt": "not an MCAP file"}
    for url, why in cases.items():
        rc, out, err = tables([url, *opts], tmp_path / url.replace("/", "_").replace("*", "x"), capsys)
        assert rc == 1 and f"ledyn_tables: {url}: {why}" in err, (url, err)
        assert "Traceback" not in err + out
    rc, out, err = tables(["s3://no-such-bucket/x/", "s3://fleet/2026/robot2/*.bag", *opts], tmp_path / "mixed", capsys)
    assert rc == 1 and "== s3://fleet/2026/robot2/old.bag ==" in out and "no such bucket" in err
    # the endpoint as boto's client takes it works the same
    rc, out, err = tables(["s3://fleet/2026/robot2/old.bag", "--storage-options", f"client_kwargs.endpoint_url={s3}"],
                          tmp_path / "client_kwargs", capsys)
    assert rc == 0 and "== s3://fleet/2026/robot2/old.bag ==" in out, err


def test_an_unreachable_endpoint_is_named(aws_env, tmp_path, capsys):
    import socket
    with socket.socket() as s:                # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = ["--storage-options", f"endpoint_url=http://127.0.0.1:{port}"]
    rc, out, err = tables(["s3://fleet/2026/", *endpoint, "--storage-options", "config_kwargs.retries.max_attempts=1"],
                          tmp_path / "out", capsys)
    assert rc == 1 and "Traceback" not in err
    assert "ledyn_tables: s3://fleet/2026/: EndpointConnectionError: Could not connect to the endpoint URL" in err, err
    # an option s3fs does not take is named as such (s3fs passes it on, the session refuses it)
    rc, out, err = tables(["s3://fleet/2026/", *endpoint, "--storage-options", "retries=1"], tmp_path / "o2", capsys)
    assert rc == 1 and "s3://fleet/2026/: a --storage-options key this filesystem does not take" in err, err


@pytest.fixture
def s3_with_auth(aws_env, fleet):
    """Its own moto server that checks credentials: a user 'reader' with an access key, then every
    request authenticated (moto's reset-auth)."""
    import boto3
    with moto_server(reset=False) as endpoint:                   # the s3 fixture's buckets stay
        iam = boto3.client("iam", endpoint_url=endpoint)
        iam.create_user(UserName="reader")
        key = iam.create_access_key(UserName="reader")["AccessKey"]
        iam.put_user_policy(UserName="reader", PolicyName="read", PolicyDocument=json.dumps(
            {"Version": "2012-10-17", "Statement": [{"Effect": "Allow", "Action": ["s3:*"], "Resource": "*"}]}))
        fs = s3fs_for(endpoint)
        fs.mkdir("private")
        fs.put(f"{fleet}/robot2/old.bag", "private/old.bag")
        reset_auth(endpoint, b"0")
        (aws_env / "credentials").write_text(f"[reader]\naws_access_key_id = {key['AccessKeyId']}\n"
                                             f"aws_secret_access_key = {key['SecretAccessKey']}\n")
        try:
            yield endpoint, key
        finally:
            (aws_env / "credentials").unlink()
            reset_auth(endpoint, b"inf")      # moto keeps this per process: every server of it


def reset_auth(endpoint: str, count: bytes) -> None:
    """moto's switch: requests after the next ``count`` are authenticated."""
    req = urllib.request.Request(f"{endpoint}/moto-api/reset-auth", data=count, method="POST",
                                 headers={"Content-Type": "text/plain"})
    assert json.loads(urllib.request.urlopen(req).read())["status"] == "ok"


def test_s3_anonymous_and_with_credentials(s3_with_auth, tmp_path, capsys, loopback_only):
    endpoint, key = s3_with_auth
    url = "s3://private/old.bag"
    good = [f"key={key['AccessKeyId']}", f"secret={key['SecretAccessKey']}"]
    for options, ok in (([], False),                              # the dummy environment keys
                        (["anon=true"], False),                   # unsigned
                        (["key=AKIAWRONG", "secret=x"], False),
                        (good, True),
                        (["profile=reader"], True)):              # the shared credentials file
        argv = [url, "--storage-options", f"endpoint_url={endpoint}"]
        for o in options:
            argv += ["--storage-options", o]
        rc, out, err = tables(argv, tmp_path / f"out{len(list(tmp_path.iterdir()))}", capsys)
        assert "Traceback" not in err
        if ok:
            assert rc == 0 and "== s3://private/old.bag ==" in out, (options, err)
        else:
            assert rc == 1 and f"ledyn_tables: {url}: access denied" in err, (options, err)


def test_s3_anonymous_reads_a_public_object_only(s3, tmp_path, capsys, loopback_only):
    """anon=true (unsigned requests): an object anyone may read (ACL public-read) reads; a private
    one is access denied, named."""
    anon = ["--storage-options", f"endpoint_url={s3}", "--storage-options", "anon=true"]
    rc, out, err = tables(["s3://open/old.bag", *anon], tmp_path / "public", capsys)
    assert rc == 0 and "== s3://open/old.bag ==" in out and "(complete)" in out, err
    rc, out, err = tables(["s3://fleet/2026/robot2/old.bag", *anon], tmp_path / "private", capsys)
    assert rc == 1 and "ledyn_tables: s3://fleet/2026/robot2/old.bag: access denied" in err, err


# ---- GCS on loopback: gcp-storage-emulator --------------------------------------------------------
@pytest.fixture(scope="module")
def gcs(fleet):
    from gcp_storage_emulator.server import create_server
    server = create_server("127.0.0.1", 0, in_memory=True, default_bucket="fleet")
    server.start()
    try:
        host, port = server._api._httpd.server_address[:2]
        assert host == "127.0.0.1"
        endpoint = f"http://127.0.0.1:{port}"
        import gcsfs
        fs = gcsfs.GCSFileSystem(endpoint_url=endpoint, token="anon", skip_instance_cache=True)
        fs.put(f"{fleet}/", "fleet/2026/", recursive=True)
        yield endpoint
    finally:
        server.stop()


def test_gcs_tables_are_byte_identical_to_the_local_bags(gcs, fleet, tmp_path, capsys, loopback_only):
    rc, _, err = tables([str(fleet)], tmp_path / "local", capsys)
    assert rc == 0, err
    rc, out, err = tables(["gs://fleet/2026/", "--storage-options", f"endpoint_url={gcs}",
                           "--storage-options", "token=anon"], tmp_path / "gs", capsys)
    assert rc == 0, err
    same_tables(tmp_path / "local", tmp_path / "gs", str(fleet), "gs://fleet/2026")
    assert "== gs://fleet/2026/robot2/arm_db3 ==" in out
    opts = {"endpoint_url": gcs, "token": "anon"}
    assert [r.url for r in expand_bags(["gs://fleet/2026/*/arm_*"], opts)] == \
        ["gs://fleet/2026/robot1/arm_mcap", "gs://fleet/2026/robot2/arm_db3"]
    rc, _, err = tables(["gs://no-such-bucket/x/", "--storage-options", f"endpoint_url={gcs}",
                         "--storage-options", "token=anon"], tmp_path / "missing", capsys)
    assert rc == 1 and "ledyn_tables: gs://no-such-bucket/x/: no such bucket 'no-such-bucket'" in err, err


# ---- memory: a remote MCAP streams in blocks -------------------------------------------------------
def big_mcap(path: Path, total: int, message: int = 64 * 1024) -> int:
    """An MCAP of ``total`` bytes of incompressible messages (1 MiB chunks); returns the count."""
    from mcap.writer import CompressionType, Writer
    rng = np.random.default_rng(3)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2**20, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("test_msgs/msg/Blob", "ros2msg", b"uint8[] data")
        cid = w.register_channel("/blob", "cdr", sid)
        n = total // message
        for i in range(n):
            w.add_message(cid, log_time=i * 1000, publish_time=i * 1000, data=rng.bytes(message))
        w.finish()
    return n


MEMORY_PROBE = """
import json, sys, tracemalloc
from ledyn_ros.bags.locations import expand_bags
from ledyn_ros.bags.sources import open_bag
ref = expand_bags([sys.argv[1]], {"endpoint_url": sys.argv[2]})[0]
stream = open_bag(ref)
tracemalloc.start()
count = sum(1 for _ in stream.messages())
streamed = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
tracemalloc.start()
with ref.open() as f:
    size = len(f.read())
held = tracemalloc.get_traced_memory()[1]
print(json.dumps({"count": count, "complete": stream.report.complete, "streamed": streamed, "held": held,
                  "size": size, "data_size": ref.data_size}))
"""


def test_s3_mcap_memory_stays_bounded_by_the_block_size(s3, aws_env, tmp_path):
    """Streaming a 48 MiB MCAP from S3 holds a few blocks at a time (tracemalloc's peak in a process
    of its own: the server's memory is not counted), not the bag; control: reading it whole does."""
    import subprocess
    from ledyn_ros.bags.locations import BLOCK_SIZE
    path = tmp_path / "big.mcap"
    n = big_mcap(path, 48 * 2**20)
    s3fs_for(s3).put_file(str(path), "fleet/big/big.mcap")
    out = subprocess.run([sys.executable, "-c", MEMORY_PROBE, "s3://fleet/big/big.mcap", s3], capture_output=True,
                         text=True, timeout=600, env=dict(os.environ))
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["count"] == n and r["complete"] and r["size"] == r["data_size"] == path.stat().st_size
    assert r["held"] > r["size"] > 12 * BLOCK_SIZE                   # the control sees a whole bag
    assert r["streamed"] < 6 * BLOCK_SIZE, f"peak {r['streamed'] / 2**20:.1f} MiB streaming a 48 MiB bag"


STORAGE_CASES = {          # a bag folder's files -> its storage (ledyn_ros.bags.storage's rule)
    "only_mcap": ({"only_mcap_0.mcap": b"\x89MCAP0\r\n"}, "mcap"),
    "only_db3": ({"only_db3_0.db3": b"SQLite format 3\x00"}, "sqlite3"),
    "files_win": ({"metadata.yaml": b"rosbag2_bagfile_information: {storage_identifier: sqlite3}\n",
                   "files_win_0.mcap": b"\x89MCAP0\r\n"}, "mcap"),
    "mixed_by_metadata": ({"metadata.yaml": b"rosbag2_bagfile_information: {storage_identifier: sqlite3}\n",
                           "mixed_by_metadata_0.mcap": b"\x89MCAP0\r\n",
                           "mixed_by_metadata_0.db3": b"SQLite format 3\x00"}, "sqlite3"),
    "mixed_no_metadata": ({"mixed_no_metadata_0.mcap": b"\x89MCAP0\r\n",
                           "mixed_no_metadata_0.db3": b"SQLite format 3\x00"}, "mcap"),
    "metadata_only": ({"metadata.yaml": b"rosbag2_bagfile_information: {storage_identifier: sqlite3}\n"},
                      "sqlite3"),        # no data file: opening it says so (the bag's own error)
    "no_data": ({"notes.txt": b"x"}, None),
}


def test_a_bags_storage_is_told_by_one_rule_locally_and_remotely(tmp_path):
    """The same folders, on disk and in fsspec's in-memory filesystem (a remote one to the rule):
    each gets the same storage both ways; a folder without a data file is an error naming it."""
    import fsspec

    from ledyn_ros.bags.storage import storage_of
    mem = fsspec.filesystem("memory")
    root = f"/storage_rule_{os.getpid()}"
    try:
        for name, (files, expected) in STORAGE_CASES.items():
            for fname, data in files.items():
                (tmp_path / name).mkdir(exist_ok=True)
                (tmp_path / name / fname).write_bytes(data)
                mem.pipe(f"{root}/{name}/{fname}", data)
            local_dir, remote_dir = tmp_path / name, f"memory://{root}/{name}"
            if expected is None:
                with pytest.raises(BagError, match=r"no_data: a folder without an \.mcap or \.db3 file"):
                    storage_of(local_dir)
                with pytest.raises(BagError, match="no_data"):
                    expand_bags([remote_dir])
                continue
            assert storage_of(local_dir) == expected, name
            (local,) = expand_bags([local_dir])
            (remote,) = expand_bags([remote_dir])
            assert (local.storage, remote.storage) == (expected, expected), name
            assert Path(local.data_url).name == remote.data_url.rsplit("/", 1)[-1], name   # "" == "" too
        # loose files, told by their first bytes locally and (without a known suffix) remotely
        for fname, expected in (("a.bin", "sqlite3"), ("b.bin", "mcap")):
            data = b"SQLite format 3\x00" if expected == "sqlite3" else b"\x89MCAP0\r\n"
            (tmp_path / fname).write_bytes(data)
            mem.pipe(f"{root}/{fname}", data)
            assert expand_bags([tmp_path / fname])[0].storage == expected
            assert expand_bags([f"memory://{root}/{fname}"])[0].storage == expected
    finally:
        mem.rm(root, recursive=True)
