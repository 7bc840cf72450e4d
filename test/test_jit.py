"""Machine-code kernels (ledyn_ros/dynamics/jit.py): the same numbers as the Python kernels, bit for
bit; switched to when asked or after enough calls; the Python kernels whenever numba cannot serve."""
import json
import subprocess
import sys

import numba  # noqa: F401 - the jit extra, pinned in requirements/test.lock: the compiled path is tested, never skipped
import numpy as np
import pytest

from ledyn_ros.dynamics import OneState, inverse_dynamics, jit, load_model, split_torques
from ledyn_ros.dynamics.newton_euler import _trace_split, _trace_total, kernels, payload_vector

MODELS = {
    "puma560": load_model("puma560"),
    "stanford+body": load_model("stanford").with_payload(1.5, com=(0.01, -0.02, 0.05),
                                                         inertia=np.diag([2e-3, 3e-3, 4e-3])),
    "planar2+paper": load_model("planar2").with_payload(0.5, payload_model="paper"),
}


def random_args(model, rng, k):
    q = rng.uniform(-np.pi, np.pi, size=(k, model.n))
    q[:, model.prismatic] = rng.uniform(0.3, 1.2, size=(k, int(model.prismatic.sum())))
    return np.concatenate([q, rng.normal(scale=3, size=(k, 2 * model.n))], axis=1)


@pytest.mark.parametrize("name", MODELS)
def test_compiled_kernels_equal_the_python_ones_bit_for_bit(name, rng):
    model = MODELS[name]
    k = kernels(model)
    pay = k.payload
    for kern in (k.split, k.total):
        fast = kern.compiled()
        assert fast is not kern.scalar, kern.jit_status
        assert kern.jit_status.startswith("compiled by numba")
        for row in random_args(model, rng, 300):
            args = (*row.tolist(), *pay)
            assert fast(*args) == kern.scalar(*args)      # tuples of floats: every bit


def test_compiled_path_through_the_public_calls(rng):
    model = MODELS["stanford+body"]
    arm = OneState(model)
    assert arm.compile().startswith("compiled by numba") and arm.compiled
    row = random_args(model, rng, 1)[0]
    q, qd, qdd = np.split(row, 3)
    split = split_torques(model, q, qd, qdd)
    batch = split_torques(model, q[None], qd[None], qdd[None])   # numpy path, never compiled
    np.testing.assert_allclose(split.total, batch.total[0], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(inverse_dynamics(model, q, qd, qdd), split.total, rtol=1e-13, atol=1e-12)


def test_one_switches_after_auto_after_calls(monkeypatch):
    monkeypatch.setenv("LEDYN_JIT", "auto")
    monkeypatch.setattr(jit, "AUTO_AFTER", 5)
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)                       # a kernel of its own, not the shared one
    args = [0.1] * (3 * model.n) + list(payload_vector(model))
    first = kern.one
    for _ in range(4):
        kern.one(*args)
    assert kern.one is first and kern.jit_status == "not compiled"
    kern.one(*args)                                  # the 5th call compiles
    assert kern.one is not first and kern.jit_status.startswith("compiled")
    assert kern.one(*args) == kern.scalar(*args)


def test_modes_off_and_always(monkeypatch):
    model = MODELS["planar2+paper"]
    args = [0.2] * (3 * model.n) + list(payload_vector(model))
    monkeypatch.setenv("LEDYN_JIT", "off")
    kern = _trace_split(model)
    assert kern.one is kern.scalar
    assert OneState(model).compile().startswith("off")
    monkeypatch.setenv("LEDYN_JIT", "always")
    kern = _trace_split(model)
    kern.one(*args)
    assert kern.jit_status.startswith("compiled") and kern.one(*args) == kern.scalar(*args)


def test_without_numba_the_python_kernel_stays(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ImportError
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)
    assert kern.compiled() is kern.scalar and kern.jit_status == "numba not installed"
    assert kern.one is kern.scalar


def test_unwritable_cache_compiles_in_memory(monkeypatch, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("LEDYN_CACHE_DIR", str(blocker))       # cannot hold a folder
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)
    fast = kern.compiled()
    assert fast is not kern.scalar and "not cached" in kern.jit_status
    args = [0.3] * (3 * model.n) + list(payload_vector(model))
    assert fast(*args) == kern.scalar(*args)


def test_a_later_process_loads_the_cached_kernel(tmp_path):
    code = ("import sys; from ledyn_ros.dynamics import load_model; "
            "from ledyn_ros.dynamics import OneState; "
            "print(OneState(load_model('planar2')).compile())")
    env = {"LEDYN_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        assert f"cached in {tmp_path / 'kernels'}" in out.stdout, out.stdout
    sources = sorted(p.name for p in (tmp_path / "kernels").glob("ledyn_kernel_*.py"))
    assert len(sources) == 2                                    # total and split, written once
    index = list((tmp_path / "kernels" / "__pycache__").glob("ledyn_kernel_*.nbi"))
    assert len(index) == 2                                      # numba's own cache of each


def test_compiled_kernels_are_called_past_numba_type_dispatch():
    """``one`` is the machine code itself (jit.direct), not numba's dispatcher, which spends ~1 µs
    finding the types of 28 float arguments; a wrong call still fails cleanly."""
    from numba.core.dispatcher import Dispatcher
    model = MODELS["puma560"]
    k = kernels(model)
    for kern in (k.split, k.total):
        fast = kern.compiled()
        assert not isinstance(fast, Dispatcher) and kern.one is fast
        with pytest.raises(TypeError):
            fast(1.0)                                # too few arguments
        with pytest.raises(TypeError):
            fast(*([None] * len(kern.input_names)))  # no floats
    not_compiled = object()
    assert jit.direct(not_compiled) is not_compiled  # nothing to bypass: returned as it is


def test_typing_memo_serves_the_repeated_float_operations_and_is_removed(rng):
    """jit.float_typing_memo: while a kernel compiles, numba's signature of each float operation is
    found once and reused for the other ~10³ (typing and lowering); the machine code is the same (bit
    for bit the Python kernel) and numba's own method is back afterwards."""
    import math

    from numba.core import types
    original = types.Function.get_call_type
    model = MODELS["puma560"]
    kern = _trace_total(model)                        # a kernel of its own, compiled here in memory
    ns = {"sin": math.sin, "cos": math.cos}
    exec(kern.source, ns)
    fn = numba.njit(ns[kern.name])
    args = (*random_args(model, rng, 1)[0].tolist(), *payload_vector(model))
    with jit.float_typing_memo() as stats:
        got = fn(*args)                               # numba compiles on the first call
    assert types.Function.get_call_type is original
    assert stats["misses"] <= 12 and stats["hits"] > kern.n_ops, stats
    assert got == kern.scalar(*args)


@pytest.mark.parametrize("name", ["puma560", "stanford+body"])
def test_compiled_batch_equals_the_one_state_kernels_bit_for_bit(name, rng, monkeypatch):
    """The batch in machine code (jit.batch_wanted: LEDYN_JIT=always here) on two threads, inputs
    of any layout, against OneState state by state: every bit of every part."""
    monkeypatch.setenv("LEDYN_JIT", "always")
    monkeypatch.setenv("LEDYN_THREADS", "2")
    model = MODELS[name]
    one = OneState(model)
    one.compile()
    N = 2500                                          # two ranges of states, one per thread
    row = random_args(model, rng, N)
    q, qd, qdd = (np.ascontiguousarray(x) for x in np.split(row, 3, axis=1))
    qd = np.asfortranarray(qd)                        # not C order: copied for the kernel, same numbers
    split = split_torques(model, q, qd, qdd)
    total = inverse_dynamics(model, q, qd, qdd)
    k = kernels(model)
    assert k.split.batch_jit_status.startswith("compiled by numba")
    assert k.total.batch_jit_status.startswith("compiled by numba")
    for i in range(N):
        parts = one.split(q[i].tolist(), qd[i].tolist(), qdd[i].tolist())
        for field in ("inertial", "coriolis", "gravity", "total"):
            assert getattr(parts, field) == tuple(getattr(split, field)[i].tolist()), (i, field)
        assert one.total(q[i].tolist(), qd[i].tolist(), qdd[i].tolist()) == tuple(total[i].tolist())


def test_batch_ranges_cover_every_state_once(monkeypatch):
    monkeypatch.setenv("LEDYN_THREADS", "3")
    seen = []
    jit.run_split(lambda lo, hi: seen.append((lo, hi)), 10_000)
    assert len(seen) == 3
    assert sorted(i for lo, hi in seen for i in range(lo, hi)) == list(range(10_000))
    seen.clear()
    jit.run_split(lambda lo, hi: seen.append((lo, hi)), 100)     # too few to share: one range
    assert seen == [(0, 100)]


def test_which_batches_are_compiled(monkeypatch):
    monkeypatch.setenv("LEDYN_JIT", "auto")
    assert not jit.batch_wanted(jit.AUTO_BATCH - 1) and jit.batch_wanted(jit.AUTO_BATCH)
    monkeypatch.setenv("LEDYN_JIT", "off")
    assert not jit.batch_wanted(10 ** 9)
    monkeypatch.setenv("LEDYN_JIT", "always")
    assert jit.batch_wanted(1)


def test_without_numba_the_batch_stays_numpy(monkeypatch, rng):
    monkeypatch.setitem(sys.modules, "numba", None)
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)
    assert kern.batch_compiled(3, model.n) is None and kern.batch_jit_status == "numba not installed"
    monkeypatch.setenv("LEDYN_JIT", "always")         # wanted, cannot be had: numpy, same numbers to rounding
    import ledyn_ros.dynamics.newton_euler as ne
    monkeypatch.setitem(ne._KERNELS, ("total", ne._fingerprint(model)), kern)
    fresh = load_model("planar2").with_payload(0.5, payload_model="paper")     # looks its kernels up anew
    row = random_args(fresh, rng, 50)
    q, qd, qdd = np.split(row, 3, axis=1)
    got = inverse_dynamics(fresh, q, qd, qdd)
    want = [OneState(fresh).total(*(x[i].tolist() for x in (q, qd, qdd))) for i in range(50)]
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-12)


def planted_cache(tmp_path, source):
    """A cache folder with a module planted under the name the kernel ``source`` is cached by; the
    module leaves a marker file when it is imported."""
    d = tmp_path / "cache" / "kernels"
    d.mkdir(parents=True)
    marker = tmp_path / "planted_module_ran"
    (d / f"{jit.kernel_module_name(source)}.py").write_text(
        f"open({str(marker)!r}, 'w').close()\n\ndef {_trace_total(MODELS['planar2+paper']).name}(*a):\n"
        "    return (0.0,) * 2\n")
    return d, marker


def test_a_planted_cache_module_is_never_imported(monkeypatch, tmp_path):
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)
    d, marker = planted_cache(tmp_path, kern.source)
    monkeypatch.setenv("LEDYN_CACHE_DIR", str(d.parent))
    fast, status = jit.compile_source(kern.name, kern.source, len(kern.input_names))
    assert not marker.exists(), "the planted module was imported"
    assert "cache refused" in status and "not the source generated" in status, status
    args = [0.3] * (3 * model.n) + list(payload_vector(model))
    assert fast(*args) == kern.scalar(*args)                   # compiled in memory from the real source


@pytest.mark.parametrize("where", ["folder", "parent", "file"])
def test_a_cache_others_may_write_is_refused(monkeypatch, tmp_path, where):
    model = MODELS["planar2+paper"]
    kern = _trace_total(model)
    base = tmp_path / "cache"
    monkeypatch.setenv("LEDYN_CACHE_DIR", str(base))
    fast, status = jit.compile_source(kern.name, kern.source, len(kern.input_names))
    assert status.startswith("compiled by numba") and "cached in" in status, status
    target = {"folder": base / "kernels", "parent": base,
              "file": base / "kernels" / f"{jit.kernel_module_name(kern.source)}.py"}[where]
    target.chmod(target.stat().st_mode | 0o002)
    fast, status = jit.compile_source(kern.name, kern.source, len(kern.input_names))
    assert "cache refused" in status and "writable by group or others" in status, status
    args = [0.3] * (3 * model.n) + list(payload_vector(model))
    assert fast(*args) == kern.scalar(*args)


@pytest.mark.filterwarnings("ignore::ledyn_ros.dynamics.errors.ModelWarning")   # PR2's sensor links
def test_compiled_batch_of_a_tree_is_the_one_state_kernels_and_pinocchio(monkeypatch):
    """The 20-joint tree of the speed goal (PR2 from example-robot-data: 30 bodies, 10 of them
    mimic joints) through the compiled batch on two threads, in chunks that do not divide the
    states evenly: every bit of every part equal to OneState's, and the parts equal to Pinocchio's
    full model (mimic joints folded onto their masters) to 1e-9."""
    from urdf_reference import PARTS, description, pin_parts, rel_err, states
    monkeypatch.setenv("LEDYN_JIT", "always")
    monkeypatch.setenv("LEDYN_THREADS", "2")
    text = description("pr2_description/urdf/pr2.urdf")
    model = load_model(text)
    assert model.n == 20 and len(model.joints) == 30 and not model.serial
    N = 2 * 1024 + 77
    q, qd, qdd = states(model.n, N, seed=7)
    split = split_torques(model, q, qd, qdd)
    k = kernels(model)
    assert k.split.batch_jit_status.startswith("compiled by numba"), k.split.batch_jit_status
    one = OneState(model)
    one.compile()
    for i in range(N):
        parts = one.split(q[i].tolist(), qd[i].tolist(), qdd[i].tolist())
        for field in PARTS:
            assert getattr(parts, field) == tuple(getattr(split, field)[i].tolist()), (i, field)
    mimic = {model.joints[i].name: (model.joints[mm[0]].name, mm[1], mm[2])
             for i, mm in enumerate(model.mimic) if mm}
    pick = [0, 1, 1023, 1024, N - 1]
    ref = pin_parts(text, model.joint_names, q[pick], qd[pick], qdd[pick], mimic=mimic)
    for p in PARTS:
        assert rel_err(getattr(split, p)[pick], ref[p]) < 1e-9, p


SHARED_CACHE_CHILD = """
import json, sys, time
from pathlib import Path
import numpy as np
from ledyn_ros.dynamics import OneState, load_model
from ledyn_ros.dynamics.newton_euler import kernels
me, other, where = sys.argv[1], sys.argv[2], Path(sys.argv[3])
(where / f"ready_{me}").touch()
deadline = time.monotonic() + 600                      # a hang guard, not a measurement
while not (where / f"ready_{other}").exists():         # both start compiling together
    assert time.monotonic() < deadline, "the other process never came"
    time.sleep(0.01)
model = load_model("puma560").with_payload(0.7, com=(0.01, 0.0, 0.03), inertia=np.eye(3) * 2e-3)
one = OneState(model)
status = one.compile()
overlapped = not (where / f"done_{other}").exists()    # the other had not finished when this one had
(where / f"done_{me}").touch()
k = kernels(model)
rng = np.random.default_rng(int(me))
same = 0
for _ in range(200):
    args = (*rng.uniform(-2, 2, 3 * model.n).tolist(), *k.payload)
    same += (k.split.one(*args) == k.split.scalar(*args)) + (k.total.one(*args) == k.total.scalar(*args))
print(json.dumps({"status": status, "compiled": one.compiled, "same": same, "overlapped": overlapped}))
"""


def test_two_processes_compiling_into_one_cache_at_once(tmp_path):
    """Two fresh processes compile the same kernels into one empty cache folder at the same moment
    (each waits for the other before compiling): both end with machine code cached there and equal
    to the Python kernels bit for bit; the folder holds each kernel once, whole, and a third
    process loads both from it (numba's cache reports the loads) with the same numbers."""
    cache = tmp_path / "cache"
    env = {"LEDYN_CACHE_DIR": str(cache), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    kids = [subprocess.Popen([sys.executable, "-c", SHARED_CACHE_CHILD, me, other, str(tmp_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            for me, other in (("1", "2"), ("2", "1"))]
    results = []
    for kid in kids:
        out, err = kid.communicate(timeout=900)
        assert kid.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    for r in results:
        assert r["compiled"] and f"cached in {cache / 'kernels'}" in r["status"], r
        assert r["same"] == 400, r
    assert any(r["overlapped"] for r in results)         # the compiles did run at the same time
    d = cache / "kernels"
    sources = sorted(d.glob("ledyn_kernel_*.py"))
    assert len(sources) == 2 and not list(d.glob("*.tmp"))
    for src in sources:
        compile(src.read_text(), str(src), "exec")       # whole files, not interleaved halves
    assert len(list((d / "__pycache__").glob("ledyn_kernel_*.nbi"))) == 2
    third = subprocess.run([sys.executable, "-c", SHARED_CACHE_CHILD, "3", "3", str(tmp_path)],
                           capture_output=True, text=True, env=dict(env, NUMBA_DEBUG_CACHE="1"), timeout=900)
    assert third.returncode == 0, third.stderr
    r = json.loads(third.stdout.strip().splitlines()[-1])
    assert r["compiled"] and r["same"] == 400, r
    assert third.stdout.count("data loaded from") == 2, third.stdout
    assert "data saved to" not in third.stdout, third.stdout
