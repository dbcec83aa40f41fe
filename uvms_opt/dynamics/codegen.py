"""The package's C code generation: CasADi functions written to C, compiled once, cached on
disk and called with little overhead.

:func:`compile_functions` serves every compiled path of the package (the model's hot
functions, the plant's RK4 step, the feedback-linearisation laws and the fused FBL control
period of :mod:`uvms_opt.sim.fused`, the MPC's stage functions,
the planner's stage functions with their derivatives from :func:`with_derivatives`, the
allocator's unconstrained shortcut and the Foxglove frame tree): it writes the functions to
C with CasADi's code generator, compiles them with the system C compiler (``$CC``, else
``gcc`` or ``cc``) and loads them with ``casadi.external``.  The shared object is cached under
``$UVMS_OPT_CACHE`` (default ``~/.cache/uvms_opt``) by a hash of the generated C source, the
CasADi version, the machine and the flags, so any change gives a new file; the SHA-256 of
each library is recorded beside it (``<name>.so.sha256``).  Generating the C source only to
hash it costs more than loading the library (0.7 s of the planner's 1 s set-up, derivatives
included), so a second key is kept beside it: ``<tag>_<fingerprint>.key`` maps a fingerprint
of the functions themselves (their serialised expression graphs, the source of the
``derive`` step, the CasADi version, the machine and the flags; milliseconds to compute) to
the library and the names in it, and a hit loads the library without generating anything.
The cache heals: a cached library
that does not match its recorded hash or fails to load is rebuilt in place (atomically, so
processes healing at once are safe), with one WARNING on the ``"uvms_opt"`` logger.  Without
a working compiler the interpreted functions are returned instead (about 100 times slower)
and a WARNING with the reason is logged once per function set on the same logger.

:func:`build_functions` and :class:`CompiledModel` are the model's hot paths (forward and
inverse dynamics, M, C, D, g, the bias forces, the simulation state derivative and the
end-effector pose); ``CompiledModel.compiled`` and ``reason`` say whether they are compiled.

:class:`FastFunction` calls a function through ``Function.buffer()``: preset numpy input
and output buffers, no per-call conversion (about 1 us instead of 35 us for numpy
arguments); :meth:`FastFunction.bind_input` makes an owner's array an input buffer.
"""
from __future__ import annotations

import contextlib
import hashlib
import inspect
import json
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

_CFLAGS = ["-O3", "-fPIC", "-shared", "-fno-fast-math"]
_log = logging.getLogger("uvms_opt")
_warned: set[str] = set()  # function sets whose fallback has been logged (once per process)


def build_functions(model) -> dict[str, ca.Function]:
    """Named SX ``ca.Function`` objects of the model's hot paths."""
    n, nv = model.n_joints, model.nv
    q = ca.SX.sym("q", n)
    eta = ca.SX.sym("eta", 6)
    zeta = ca.SX.sym("zeta", nv)
    zd = ca.SX.sym("zeta_dot", nv)
    tau = ca.SX.sym("tau", nv)
    cur = ca.SX.sym("current", 3)
    x = ca.SX.sym("x", 12 + 2 * n)
    F = ca.Function
    pe, Re = model.end_effector_pose(q, eta)
    return {
        "forward_dynamics": F("forward_dynamics", [q, eta, zeta, tau, cur],
                              [model.forward_dynamics(q, eta, zeta, tau, cur)],
                              ["q", "eta", "zeta", "tau", "current"], ["zeta_dot"]),
        "inverse_dynamics": F("inverse_dynamics", [q, eta, zeta, zd, cur],
                              [model.inverse_dynamics(q, eta, zeta, zd, cur)],
                              ["q", "eta", "zeta", "zeta_dot", "current"], ["tau"]),
        "bias_forces": F("bias_forces", [q, eta, zeta, cur], [model.bias_forces(q, eta, zeta, cur)],
                         ["q", "eta", "zeta", "current"], ["n"]),
        "mass_matrix": F("mass_matrix", [q], [model.mass_matrix(q)], ["q"], ["M"]),
        "coriolis_matrix": F("coriolis_matrix", [q, zeta], [model.coriolis_matrix(q, zeta)],
                             ["q", "zeta"], ["C"]),
        "damping_matrix": F("damping_matrix", [q, zeta], [model.damping_matrix(q, zeta)], ["q", "zeta"], ["D"]),
        "restoring_forces": F("restoring_forces", [q, eta], [model.restoring_forces(q, eta)], ["q", "eta"], ["g"]),
        "state_derivative": F("state_derivative", [x, tau, cur], [model.state_derivative(x, tau, cur)],
                              ["x", "tau", "current"], ["x_dot"]),
        "end_effector_pose": F("end_effector_pose", [q, eta], [pe, Re], ["q", "eta"], ["position", "rotation"]),
    }


def cache_dir() -> Path:
    """Where compiled models are kept (``$UVMS_OPT_CACHE`` or ``~/.cache/uvms_opt``)."""
    return Path(os.environ.get("UVMS_OPT_CACHE", Path.home() / ".cache" / "uvms_opt"))


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def compile_functions(functions: list[ca.Function], tag: str, optimize: str = "-O3",
                      derive=None) -> tuple[dict[str, ca.Function], bool, str]:
    """Generate, compile (or reuse from the cache) and load ``functions``.  ``optimize``: the
    compiler's optimisation flag (``-O1`` compiles the large derivative functions of the planner
    six times faster than ``-O3``, and they run no slower).  ``derive``: a function from one of
    ``functions`` to the list of functions to compile for it (e.g. :func:`with_derivatives`),
    called only when the library is not found by its fingerprint.

    Returns ``(by_name, compiled, reason)`` (``reason``: the library's path when compiled).  A
    cached library that does not match its recorded SHA-256 or fails to load is rebuilt, with
    one WARNING on the ``"uvms_opt"`` logger naming it and what was wrong.  On any failure the
    interpreted functions are returned with ``compiled=False`` and the reason, which is also
    logged (WARNING, logger ``"uvms_opt"``) the first time it happens for this ``tag``.
    """
    flags = [optimize if f == "-O3" else f for f in _CFLAGS]
    fingerprint = _fingerprint(functions, derive, flags)
    hit = _by_fingerprint(tag, fingerprint)
    if hit is not None:
        return hit
    if derive is not None:
        functions = [g for f in functions for g in derive(f)]
    got = _compile(functions, tag, flags)
    if got[1] and fingerprint is not None:
        _record_fingerprint(tag, fingerprint, Path(got[2]), list(got[0]))
    return got


def _compile(functions: list[ca.Function], tag: str, flags: list[str]) -> tuple[dict[str, ca.Function], bool, str]:
    """:func:`compile_functions` by the hash of the generated C source."""
    interpreted = {f.name(): f for f in functions}
    cg = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
    for f in functions:
        cg.add(f)
    src = cg.dump()
    version = ca.__version__  # type: ignore[attr-defined]  # set at import, absent from the stubs
    key = hashlib.sha256((src + version + platform.machine() + " ".join(flags)).encode()).hexdigest()[:20]
    so = cache_dir() / f"{tag}_{key}.so"
    try:
        if not so.exists():
            failed = _build(src, tag, flags, so)
            if failed is not None:
                return _fallback(interpreted, tag, failed)
            return _load(so, interpreted), True, str(so)
        damage = _damage(so)
        if damage is None:
            try:
                return _load(so, interpreted), True, str(so)
            except RuntimeError as e:  # casadi.external: dlopen or a symbol failed
                damage = f"failed to load ({_load_error(e, so)})"
        failed = _build(src, tag, flags, so)
        if failed is not None:
            return _fallback(interpreted, tag, f"the cached library {so} {damage}, and rebuilding it failed: {failed}")
        _log.warning("%s: the cached library %s %s; rebuilt it", tag, so, damage)
        return _load(so, interpreted), True, str(so)
    except (OSError, RuntimeError) as e:
        return _fallback(interpreted, tag, f"{type(e).__name__}: {e}")


def _fingerprint(functions: list[ca.Function], derive, flags: list[str]) -> str | None:
    """A hash of what the library of ``functions`` is made from, or None if a function cannot
    be serialised (then only the hash of the C source is used)."""
    h = hashlib.sha256()
    try:
        for f in functions:
            h.update(f.serialize().encode())
        if derive is not None:
            h.update(inspect.getsource(derive).encode())
    except (RuntimeError, OSError, TypeError):
        return None
    version = ca.__version__  # type: ignore[attr-defined]  # set at import, absent from the stubs
    h.update((version + platform.machine() + " ".join(flags)).encode())
    return h.hexdigest()[:20]


def _key_file(tag: str, fingerprint: str) -> Path:
    return cache_dir() / f"{tag}_{fingerprint}.key"


def _by_fingerprint(tag: str, fingerprint: str | None) -> tuple[dict[str, ca.Function], bool, str] | None:
    """The library recorded for ``fingerprint``, loaded, if it is there, matches its recorded
    SHA-256 and loads; else None (the caller takes the slow path, which also heals)."""
    if fingerprint is None:
        return None
    try:
        entry = json.loads(_key_file(tag, fingerprint).read_text())
        so = cache_dir() / str(entry["library"])
        names = [str(n) for n in entry["functions"]]
        if so.name != entry["library"] or not so.exists() or _damage(so) is not None:
            return None
        return _load(so, names), True, str(so)
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        return None


def _record_fingerprint(tag: str, fingerprint: str, so: Path, names: list[str]) -> None:
    """Record (atomically; best effort) that ``fingerprint`` is the library ``so`` with the
    functions ``names``."""
    _write_small_file(_key_file(tag, fingerprint), json.dumps({"library": so.name, "functions": names}))


def compiled_c_library(src: str, tag: str) -> tuple[Path | None, str]:
    """Compile the hand-written C source ``src`` into a shared library in the cache (or reuse
    it, verified by its recorded SHA-256, like the generated libraries): ``(path, "")``, or
    ``(None, reason)`` when there is no compiler or the build fails (logged once per ``tag``,
    WARNING on the ``"uvms_opt"`` logger); the caller falls back to a Python path."""
    key = hashlib.sha256((src + platform.machine() + " ".join(_CFLAGS)).encode()).hexdigest()[:20]
    so = cache_dir() / f"{tag}_{key}.so"
    try:
        if so.exists() and _damage(so) is None:
            return so, ""
        failed = _build(src, tag, _CFLAGS, so)
    except OSError as e:
        failed = f"{type(e).__name__}: {e}"
    if failed is None:
        return so, ""
    if tag not in _warned:
        _warned.add(tag)
        _log.warning("%s: C compilation failed, using the slower Python path: %s", tag, failed)
    return None, failed


def _load_error(e: Exception, so: Path) -> str:
    """The reason in casadi.external's error about ``so`` (which lists every folder it
    searched): the dynamic loader's message for the path itself, e.g. ``file too short``."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith(f"Error code: {so}: "):
            return ln[len(f"Error code: {so}: "):][:200]
    return (lines[-1] if lines else type(e).__name__)[:200]


def _hash_file(path: Path) -> Path:
    """Where the SHA-256 of a cached library is recorded (beside it, ``<name>.so.sha256``)."""
    return path.with_name(path.name + ".sha256")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _damage(so: Path) -> str | None:
    """Why the cached library ``so`` must not be loaded (its content does not match the SHA-256
    recorded when it was built), or None (it matches, or no hash is recorded)."""
    try:
        recorded = _hash_file(so).read_text().strip()
    except FileNotFoundError:
        return None  # a library cached before hashes were recorded: loading it tells
    actual = _sha256(so)
    if recorded != actual:
        # another process may have just healed it (hash written first, then the library)
        recorded = _hash_file(so).read_text().strip()
    return None if recorded == actual else "does not match its recorded SHA-256"


def _record_hash(so: Path, digest: str | None = None) -> None:
    """Record the SHA-256 of ``so`` beside it (atomically; best effort: a read-only cache
    still serves its libraries, unverified)."""
    try:
        text = (digest or _sha256(so)) + "\n"
    except OSError:
        return
    _write_small_file(_hash_file(so), text)


def _write_small_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` in the cache atomically (a temporary file beside it, then
    one rename; mode 0644 like the libraries, not mkstemp's 0600); best effort: nothing on
    an ``OSError``."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError:
        return
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _build(src: str, tag: str, flags: list[str], so: Path) -> str | None:
    """Compile ``src`` into ``so`` and record its hash; None on success, else the reason.

    The library is compiled in a private temporary folder of the cache and moved into place
    with one atomic rename, its hash recorded just before: processes building the same
    library at once (or healing a damaged one) each put a complete library in place, and a
    reader never sees half a file.  A reader that meets the hash of one build beside the
    library of another (possible only if the compiler's output differed) rebuilds once more.
    """
    cc = _compiler()
    if cc is None:
        return "no C compiler found"
    # INFO on the "uvms_opt" logger (the command line shows it): a build takes seconds to a minute
    _log.info("compiling %s (C code of the model, first run only; cached in %s)", tag, so.parent)
    so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
        c_file = Path(tmp) / f"{tag}.c"
        c_file.write_text(src)
        out = Path(tmp) / "out.so"
        r = subprocess.run([cc, *flags, "-o", str(out), str(c_file), "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            return f"compiler failed: {r.stderr.strip()[:200]}"
        _record_hash(so, _sha256(out))
        os.replace(out, so)  # atomic: concurrent builders never see half a file
    return None


def _load(so: Path, names) -> dict[str, ca.Function]:
    """The functions ``names`` (an iterable of names, e.g. a dict by name) of the library ``so``
    (``RuntimeError`` if it does not load); records its hash if none is (a library cached
    before hashes were recorded, now known to load)."""
    loaded = {name: ca.external(name, str(so)) for name in names}
    if not _hash_file(so).exists():
        _record_hash(so)
    return loaded


def _fallback(interpreted: dict[str, ca.Function], tag: str, reason: str) -> tuple[dict[str, ca.Function], bool, str]:
    """The interpreted functions, the fallback logged once per function set ``tag``."""
    if tag not in _warned:
        _warned.add(tag)
        _log.warning("%s: C compilation failed, using the interpreted CasADi functions (much slower): %s",
                     tag, reason)
    return interpreted, False, reason


def with_derivatives(fn: ca.Function) -> list[ca.Function]:
    """``fn`` (an SX function of column-vector inputs and outputs) with the three functions
    ``casadi.external`` attaches to it by name when they are in the same library, so that
    an NLP built on the compiled ``fn`` gets compiled first and second derivatives:

    - ``jac_<name>``: CasADi's Jacobian function of ``fn``;
    - ``adj1_<name>``: its reverse derivative (one seed);
    - ``jac_adj1_<name>``: the Jacobian of the reverse derivative.  Its blocks with respect
      to ``fn``'s inputs are the Hessian of the seed-weighted outputs, built with
      ``ca.hessian`` (symmetric: 93 k instructions for the planner's collocation residual,
      against 237 k for CasADi's generic Jacobian of the adjoint, which also repeats the
      first derivatives); with respect to the seeds, the transposed Jacobian; with respect
      to the nominal outputs, zero.
    """
    name = fn.name()
    ins = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    res = fn(*ins)
    outs: list = list(res) if isinstance(res, (list, tuple)) else [res]
    for v in list(ins) + list(outs):
        if v.size2() != 1:
            raise ValueError(f"{name}: with_derivatives needs column-vector inputs and outputs")
    names_in, names_out = fn.name_in(), fn.name_out()
    seeds = [ca.SX.sym(f"adj_{o}", fn.sparsity_out(j)) for j, o in enumerate(names_out)]
    nominal = [ca.SX.sym(f"out_{o}", fn.sparsity_out(j)) for j, o in enumerate(names_out)]
    nominal_adj = [ca.SX.sym(f"out_adj_{i}", fn.sparsity_in(k)) for k, i in enumerate(names_in)]
    z = ca.vertcat(*ins)
    lag = sum(ca.dot(sd, o) for sd, o in zip(seeds, outs))
    H = ca.hessian(lag, z)[0]
    Jo = [ca.jacobian(o, z) for o in outs]
    offsets = np.cumsum([0] + [v.numel() for v in ins])
    blocks, block_names = [], []
    for k, i in enumerate(names_in):
        rows = slice(int(offsets[k]), int(offsets[k + 1]))
        for m, wrt in enumerate(names_in):
            blocks.append(H[rows, int(offsets[m]):int(offsets[m + 1])])
            block_names.append(f"jac_adj_{i}_{wrt}")
        for j, o in enumerate(names_out):
            blocks.append(ca.SX(ins[k].numel(), outs[j].numel()))
            block_names.append(f"jac_adj_{i}_out_{o}")
        for j, o in enumerate(names_out):
            blocks.append(Jo[j][:, rows].T)
            block_names.append(f"jac_adj_{i}_adj_{o}")
    jac_adj1 = ca.Function(f"jac_adj1_{name}", ins + nominal + seeds + nominal_adj, blocks,
                           list(names_in) + [f"out_{o}" for o in names_out] + [f"adj_{o}" for o in names_out]
                           + [f"out_adj_{i}" for i in names_in], block_names)
    return [fn, fn.jacobian(), fn.reverse(1), jac_adj1]


class FastFunction:
    """Call a ``ca.Function`` with minimal overhead through its buffer interface.

    ``f(a, b, ...)`` copies the arguments into preset float64 buffers, evaluates, and
    returns the outputs as numpy arrays (copies; vectors 1-D, matrices 2-D).  For the lowest
    overhead write into ``f.inputs[i]`` in place, call ``f.eval()`` and read ``f.outputs[i]``.
    For a mapped (batched) function inputs and outputs are ``(batch, dim)`` arrays.
    """

    def __init__(self, fn: ca.Function, batch: int | None = None):
        self.function = fn
        self.batch = batch
        self.name = fn.name()
        self._buf, self._eval = fn.buffer()
        self.inputs, self.outputs, self._shapes = [], [], []
        for i in range(fn.n_in()):
            a = np.zeros(self._shape(fn.size_in(i)))
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # the stubs miss this overload
            self.inputs.append(a)
        for i in range(fn.n_out()):
            shp = self._shape(fn.size_out(i))
            a = np.zeros(shp[::-1] if len(shp) == 2 and batch is None else shp)
            self._buf.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type]
            self.outputs.append(a)
            self._shapes.append(shp)

    def _shape(self, size):
        r, c = size
        if self.batch is not None:
            return (self.batch, r * c // self.batch)
        return (r,) if c == 1 else (r, c)

    def bind_input(self, i: int, array: np.ndarray) -> None:
        """Make ``array`` (float64, C-contiguous, the size of input ``i``) input buffer ``i``:
        the function then reads it in place (state shared with its owner, no copy per call)."""
        if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != self.inputs[i].size:
            raise ValueError(f"{self.name}: input {i} needs a C-contiguous float64 array of "
                             f"{self.inputs[i].size} numbers")
        self._buf.set_arg(i, memoryview(array))  # type: ignore[call-arg, arg-type]  # the stubs miss this overload
        self.inputs[i] = array  # kept alive with the buffer that points at it

    def eval(self):
        """Evaluate on the current input buffers."""
        self._eval()

    def __call__(self, *args):
        for buf, a in zip(self.inputs, args):
            np.copyto(buf, a)
        self._eval()
        if self.batch is None:
            # CasADi stores matrices column-major: the output buffer holds the transpose
            return tuple(o.T.copy() if o.ndim == 2 else o.copy() for o in self.outputs) \
                if len(self.outputs) > 1 else (self.outputs[0].T.copy() if self.outputs[0].ndim == 2
                                               else self.outputs[0].copy())
        return tuple(o.copy() for o in self.outputs) if len(self.outputs) > 1 else self.outputs[0].copy()


class CompiledModel:
    """The model's hot paths as fast callables.

    Attributes are :class:`FastFunction` objects named like the model methods
    (``forward_dynamics``, ``inverse_dynamics``, ``bias_forces``, ``mass_matrix``,
    ``coriolis_matrix``, ``damping_matrix``, ``restoring_forces``, ``state_derivative``,
    ``end_effector_pose``); their arguments always include ``current`` where the model method
    has it (pass it explicitly).  ``compiled`` is False when the interpreted fallback is in use,
    with ``reason``.

    Parameters
    ----------
    model : UVMSModel
    compile : bool
        False: skip the compiler and use the interpreted functions.
    """

    def __init__(self, model, compile: bool = True):
        self.model = model
        self.interpreted = model.functions
        fns = list(self.interpreted.values())
        if compile:
            self.functions, self.compiled, self.reason = compile_functions(fns, "uvms_model")
        else:
            self.functions, self.compiled, self.reason = dict(self.interpreted), False, "compile=False"
        for name, f in self.functions.items():
            setattr(self, name, FastFunction(f))
        self._batched: dict = {}

    def batched(self, name: str, batch: int) -> FastFunction:
        """A batched version of function ``name`` over ``batch`` states (serial map, compiled
        when the compiler works); inputs and outputs ``(batch, dim)``."""
        key = (name, batch)
        if key not in self._batched:
            mapped = self.interpreted[name].map(batch)
            if self.compiled:
                fns, ok, _ = compile_functions([mapped], f"uvms_{name}_x{batch}")
                mapped = fns[mapped.name()]
            self._batched[key] = FastFunction(mapped, batch=batch)
        return self._batched[key]
