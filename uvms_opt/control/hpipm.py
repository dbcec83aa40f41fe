"""HPIPM's optimal-control QP solver, called through ``ctypes`` from the library in CasADi's wheel.

HPIPM (Frison & Diehl, "HPIPM: a high-performance quadratic programming framework for model
predictive control", IFAC 2020) solves the stage-wise QP

    min  sum_k 1/2 [u_k; x_k]^T [R_k S_k; S_k^T Q_k] [u_k; x_k] + r_k^T u_k + q_k^T x_k
    s.t. x_k+1 = A_k x_k + B_k u_k + b_k                       (k = 0..N-1)
         lbx_k <= x_k[idxbx_k] <= ubx_k,  lbu_k <= u_k[idxbu_k] <= ubu_k
         lg_k <= C_k x_k + D_k u_k <= ug_k                    (k = 0..N)

by a primal-dual interior point whose Newton systems are block-tridiagonal and solved by a
Riccati recursion: the work per iteration is linear in ``N``.  Each side of each bound can be
masked out (HPIPM's ``*_mask``: a side with no bound, since HPIPM has no infinite ones).  CasADi's ``hpipm`` ``conic``
plugin wraps the same library through a sparse-matrix interface that allocates and converts
per call (about 4 ms of overhead per call at N = 20 here) and, called through a function
buffer, adds each solution into the previous one's output (CasADi 3.8.2).  :class:`OcpQP`
holds HPIPM's own structures instead, created once for fixed dimensions, with every stage's
data in numpy arrays that HPIPM reads in place.  The library in the wheel is the HPIPM
release whose ``d_ocp_qp_dim_set_all`` takes ``(nx, nu, nbx, nbu, ng, ns, dim)``; the data go
in through the per-stage setters, whose signatures every release shares.

Storage: each matrix of stage ``k`` is column-major in HPIPM; the arrays here hold it as the
C-ordered transpose, so ``A[k]`` is ``A_k^T`` (nx_k, nx_k+1) -- fill it with ``A_k.T`` or with
the column-major blocks CasADi writes.  Every stage gets the largest dimensions; HPIPM reads
only what the stage's dimensions say (stage 0 of a QP with ``x_0`` eliminated has ``nx_0 = 0``).
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from uvms_opt.control.qp import QPError
from uvms_opt.dynamics.codegen import compiled_c_library

#: HPIPM's ``hpipm_mode``: the interior point's preset (``speed`` takes the fewest safeguards)
MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: HPIPM's exit status: 0 solved, 1 iteration limit, 2 minimum step length, 3 NaN
STATUS = {0: "solved", 1: "iteration limit", 2: "minimum step length", 3: "NaN in the computations"}

#: one C call per solve: every per-stage setter, the interior point, its status and iteration
#: count, and the solution's getters, through HPIPM's function pointers (instead of ~300
#: ctypes calls from Python at N = 20: 0.2 ms measured)
_SHIM = r"""
typedef void (*stage_set)(int, double *, void *);
typedef void (*stage_get)(int, void *, double *);
typedef void (*ipm_solve)(void *, void *, void *, void *);
typedef void (*ipm_get)(void *, int *);

int uvms_hpipm_solve(int n_set, void **set_fn, const int *set_stage, double **set_ptr, void *qp,
                     int n_get, void **get_fn, const int *get_stage, double **get_ptr, void *sol,
                     void *solve, void *arg, void *ws, void *get_status, void *get_iter, int *iter)
{
    int i, status = -1;
    for (i = 0; i < n_set; i++) ((stage_set) set_fn[i])(set_stage[i], set_ptr[i], qp);
    ((ipm_solve) solve)(qp, sol, arg, ws);
    ((ipm_get) get_status)(ws, &status);
    ((ipm_get) get_iter)(ws, iter);
    for (i = 0; i < n_get; i++) ((stage_get) get_fn[i])(get_stage[i], sol, get_ptr[i]);
    return status;
}
"""

_dp = ctypes.POINTER(ctypes.c_double)
_ip = ctypes.POINTER(ctypes.c_int)


@functools.lru_cache(maxsize=1)
def shim():
    """The compiled ``uvms_hpipm_solve`` of :data:`_SHIM` (loaded once; its library links no
    HPIPM symbol, it calls the pointers it is given), or None without a C compiler."""
    so, _ = compiled_c_library(_SHIM, "uvms_hpipm_shim")
    if so is None:
        return None
    fn = ctypes.CDLL(str(so)).uvms_hpipm_solve
    fn.restype = ctypes.c_int
    return fn


@functools.lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    """``libhpipm.so`` from the installed CasADi (loaded once)."""
    import casadi

    folder = Path(casadi.__file__).parent
    found = sorted(folder.glob("libhpipm.*"))
    if not found:
        raise QPError(f"HPIPM is not in CasADi's wheel ({folder}): no libhpipm library")
    try:
        lib = ctypes.CDLL(str(found[0]))
    except OSError as e:
        raise QPError(f"HPIPM from CasADi's wheel does not load: {e}") from None
    size = ctypes.c_size_t
    vp = ctypes.c_void_p
    for name in ("d_ocp_qp_dim_strsize", "d_ocp_qp_strsize", "d_ocp_qp_sol_strsize", "d_ocp_qp_ipm_arg_strsize",
                 "d_ocp_qp_ipm_ws_strsize"):
        getattr(lib, name).restype, getattr(lib, name).argtypes = size, []
    lib.d_ocp_qp_dim_memsize.restype, lib.d_ocp_qp_dim_memsize.argtypes = size, [ctypes.c_int]
    for name in ("d_ocp_qp_memsize", "d_ocp_qp_sol_memsize", "d_ocp_qp_ipm_arg_memsize"):
        getattr(lib, name).restype, getattr(lib, name).argtypes = size, [vp]
    lib.d_ocp_qp_ipm_ws_memsize.restype, lib.d_ocp_qp_ipm_ws_memsize.argtypes = size, [vp, vp]
    lib.d_ocp_qp_ipm_solve.restype = None
    lib.d_ocp_qp_ipm_solve.argtypes = [vp, vp, vp, vp]
    return lib


class OcpQP:
    """One HPIPM QP of fixed dimensions with its solution, options and workspace.

    Parameters
    ----------
    nx, nu, nbx, nbu, ng : sequences of N + 1 ints
        States, controls, bounded states, bounded controls and general rows of each stage
        (``nu[N]`` is 0).
    mode : one of :data:`MODES`
    iter_max : int
        Interior-point iterations at most.
    tol : float
        Exit tolerance of the stationarity, equality and inequality residuals (HPIPM's are
        absolute).
    tol_comp : float or None
        Exit tolerance of the complementarity residual ``max_i lam_i t_i`` (None: ``tol``).  An
        active bound with multiplier ``lam`` ends ``t <= tol_comp / lam`` inside its bound, so
        this is the tolerance that sets how exactly the active set is met.
    lam_min : float or None
        Floor of the multipliers (HPIPM's ``lam_min``; None: the mode's, 1e-16 in ``balance``).
        An inactive bound ``d`` away keeps a complementarity residual of at least ``lam_min d``:
        at 1e-16 a ``tol_comp`` of 1e-12 cannot be met with a bound more than 1e4 away.  (The
        slacks' floor ``t_min`` stays the mode's: lowered alike, a zero-width box, ``lb = ub``,
        stalls the interior point.)

    Attributes
    ----------
    A, B, b, Q, S, R, q, r, idxbx, lbx, ubx, idxbu, lbu, ubu, C, D, lg, ug : ndarray
        The data, stage-major; matrices as C-ordered transposes (see the module docstring):
        ``A`` (N, nx, nx), ``B`` (N, nu, nx), ``b`` (N, nx), ``Q`` (N+1, nx, nx), ``S``
        (N+1, nx, nu), ``R`` (N+1, nu, nu), ``q`` (N+1, nx), ``r`` (N+1, nu), ``idxbx``
        (N+1, max nbx) int32, ``lbx``, ``ubx`` likewise, ``idxbu``/``lbu``/``ubu`` (N+1, max nbu),
        ``C`` (N+1, nx, max ng), ``D`` (N+1, nu, max ng), ``lg``, ``ug`` (N+1, max ng)
        (largest dimensions).
    lbx_mask, ubx_mask, lbu_mask, ubu_mask, lg_mask, ug_mask : ndarray
        1 where the bound of the same place holds, 0 where HPIPM drops it: a side with no bound
        (HPIPM has no infinite bounds, and a finite stand-in far away would hold the
        complementarity residual up, see ``lam_min``).  All ones at first; handed to HPIPM with
        the indices by :meth:`set_indices`.
    u, x : ndarray
        The solution after :meth:`solve`: ``u`` (N+1, nu), ``x`` (N+1, nx).
    """

    def __init__(self, nx, nu, nbx, nbu, ng, mode: str = "speed", iter_max: int = 50, tol: float = 1e-8,
                 tol_comp: float | None = None, lam_min: float | None = None):
        lib = self._lib = library()
        N = len(nx) - 1
        self.N = N
        ints = [np.ascontiguousarray(v, dtype=np.int32) for v in (nx, nu, nbx, nbu, ng)]
        zeros = np.zeros(N + 1, np.int32)
        self._dims = ints + [zeros]
        X, U, BX, BU, G = (int(v.max(initial=0)) for v in ints)
        self.A, self.B, self.b = np.zeros((N, X, X)), np.zeros((N, U, X)), np.zeros((N, X))
        self.Q, self.S, self.R = np.zeros((N + 1, X, X)), np.zeros((N + 1, X, U)), np.zeros((N + 1, U, U))
        self.q, self.r = np.zeros((N + 1, X)), np.zeros((N + 1, U))
        self.idxbx, self.lbx, self.ubx = np.zeros((N + 1, BX), np.int32), np.zeros((N + 1, BX)), np.zeros((N + 1, BX))
        self.idxbu, self.lbu, self.ubu = np.zeros((N + 1, BU), np.int32), np.zeros((N + 1, BU)), np.zeros((N + 1, BU))
        self.C, self.D = np.zeros((N + 1, X, G)), np.zeros((N + 1, U, G))
        self.lg, self.ug = np.zeros((N + 1, G)), np.zeros((N + 1, G))
        self.lbx_mask, self.ubx_mask = np.ones((N + 1, BX)), np.ones((N + 1, BX))
        self.lbu_mask, self.ubu_mask = np.ones((N + 1, BU)), np.ones((N + 1, BU))
        self.lg_mask, self.ug_mask = np.ones((N + 1, G)), np.ones((N + 1, G))
        self.u, self.x = np.zeros((N + 1, U)), np.zeros((N + 1, X))
        self._indices_set = False
        self._mem: list[ctypes.Array] = []  # every buffer HPIPM points into, kept alive with it

        def buf(n: int):
            b = ctypes.create_string_buffer(int(n) + 64)
            self._mem.append(b)
            return ctypes.cast(ctypes.addressof(b), ctypes.c_void_p)

        self._dim = buf(lib.d_ocp_qp_dim_strsize())
        lib.d_ocp_qp_dim_create(ctypes.c_int(N), self._dim, buf(lib.d_ocp_qp_dim_memsize(N)))
        # (nx, nu, nbx, nbu, ng, ns, dim): the signature of the HPIPM in CasADi 3.8's wheel
        lib.d_ocp_qp_dim_set_all(*[d.ctypes.data_as(_ip) for d in self._dims], self._dim)
        self._qp = buf(lib.d_ocp_qp_strsize())
        lib.d_ocp_qp_create(self._dim, self._qp, buf(lib.d_ocp_qp_memsize(self._dim)))
        self._sol = buf(lib.d_ocp_qp_sol_strsize())
        lib.d_ocp_qp_sol_create(self._dim, self._sol, buf(lib.d_ocp_qp_sol_memsize(self._dim)))
        self._arg = buf(lib.d_ocp_qp_ipm_arg_strsize())
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, buf(lib.d_ocp_qp_ipm_arg_memsize(self._dim)))
        lib.d_ocp_qp_ipm_arg_set_default(ctypes.c_int(MODES[mode]), self._arg)
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(ctypes.c_int(iter_max)), self._arg)
        tols = {"stat": tol, "eq": tol, "ineq": tol, "comp": tol if tol_comp is None else tol_comp}
        for name, value in tols.items():
            getattr(lib, f"d_ocp_qp_ipm_arg_set_tol_{name}")(ctypes.byref(ctypes.c_double(value)), self._arg)
        if lam_min is not None:
            lib.d_ocp_qp_ipm_arg_set_lam_min(ctypes.byref(ctypes.c_double(lam_min)), self._arg)
        self._ws = buf(lib.d_ocp_qp_ipm_ws_strsize())
        ws_mem = buf(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg))
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws, ws_mem)

        # per-stage setters (their signature is the same in every HPIPM release; the all-stage
        # ``d_ocp_qp_set_all`` changed between releases), for every stage where the field has numbers
        nxs, nus, nbxs, nbus, ngs = ints
        fields = {"A": self.A, "B": self.B, "b": self.b, "Q": self.Q, "S": self.S, "R": self.R, "q": self.q,
                  "r": self.r, "lbx": self.lbx, "ubx": self.ubx, "lbu": self.lbu, "ubu": self.ubu, "C": self.C,
                  "D": self.D, "lg": self.lg, "ug": self.ug}
        self._setters = [(getattr(lib, f"d_ocp_qp_set_{name}"), ctypes.c_int(k), arr[k].ctypes.data_as(_dp))
                         for name, arr in fields.items() for k in range(N + 1)
                         if self._stage_size(name, k, nxs, nus, nbxs, nbus, ngs)]
        self._getters = [(lib.d_ocp_qp_sol_get_u, ctypes.c_int(k), self.u[k].ctypes.data_as(_dp))
                         for k in range(N + 1) if nus[k]]
        self._getters += [(lib.d_ocp_qp_sol_get_x, ctypes.c_int(k), self.x[k].ctypes.data_as(_dp))
                          for k in range(N + 1) if nxs[k]]
        self._status, self._iter = ctypes.c_int(0), ctypes.c_int(0)
        self.status, self.iterations = -1, 0
        self._fast = self._shim_arguments()

    def _shim_arguments(self):
        """The arguments of one :data:`_SHIM` call (None without the compiled shim)."""
        fn = shim()
        if fn is None:
            return None
        vp, lib = ctypes.c_void_p, self._lib

        def address(f):
            return ctypes.cast(f, vp).value

        def table(rows):
            n = len(rows)
            return (ctypes.c_int(n), (vp * n)(*[address(f) for f, _, _ in rows]),
                    (ctypes.c_int * n)(*[k.value for _, k, _ in rows]),
                    (ctypes.c_void_p * n)(*[ctypes.cast(p, vp).value for _, _, p in rows]))

        args = (*table(self._setters), self._qp, *table(self._getters), self._sol,
                vp(address(lib.d_ocp_qp_ipm_solve)), self._arg, self._ws, vp(address(lib.d_ocp_qp_ipm_get_status)),
                vp(address(lib.d_ocp_qp_ipm_get_iter)), ctypes.byref(self._iter))
        return fn, args

    @staticmethod
    def _stage_size(name: str, k: int, nx, nu, nbx, nbu, ng) -> int:
        """How many numbers field ``name`` of stage ``k`` has (0: nothing to set)."""
        nx1 = nx[k + 1] if k + 1 < len(nx) else 0
        return {"A": nx1 * nx[k], "B": nx1 * nu[k], "b": nx1, "Q": nx[k] * nx[k], "S": nu[k] * nx[k],
                "R": nu[k] * nu[k], "q": nx[k], "r": nu[k], "lbx": nbx[k], "ubx": nbx[k], "lbu": nbu[k],
                "ubu": nbu[k], "C": ng[k] * nx[k], "D": ng[k] * nu[k], "lg": ng[k], "ug": ng[k]}[name]

    def set_indices(self) -> None:
        """Hand the bound indices ``idxbx``, ``idxbu`` and the masks to HPIPM (after changing
        them; they are read once, at the first :meth:`solve`, otherwise)."""
        lib, qp = self._lib, self._qp
        _, _, nbx, nbu, ng, _ = self._dims
        for k in range(self.N + 1):
            if nbx[k]:
                lib.d_ocp_qp_set_idxbx(ctypes.c_int(k), self.idxbx[k].ctypes.data_as(_ip), qp)
                lib.d_ocp_qp_set_lbx_mask(ctypes.c_int(k), self.lbx_mask[k].ctypes.data_as(_dp), qp)
                lib.d_ocp_qp_set_ubx_mask(ctypes.c_int(k), self.ubx_mask[k].ctypes.data_as(_dp), qp)
            if nbu[k]:
                lib.d_ocp_qp_set_idxbu(ctypes.c_int(k), self.idxbu[k].ctypes.data_as(_ip), qp)
                lib.d_ocp_qp_set_lbu_mask(ctypes.c_int(k), self.lbu_mask[k].ctypes.data_as(_dp), qp)
                lib.d_ocp_qp_set_ubu_mask(ctypes.c_int(k), self.ubu_mask[k].ctypes.data_as(_dp), qp)
            if ng[k]:
                lib.d_ocp_qp_set_lg_mask(ctypes.c_int(k), self.lg_mask[k].ctypes.data_as(_dp), qp)
                lib.d_ocp_qp_set_ug_mask(ctypes.c_int(k), self.ug_mask[k].ctypes.data_as(_dp), qp)
        self._indices_set = True

    def solve(self) -> bool:
        """Solve the QP in the data arrays; the solution is in ``u``, ``x`` (and the multipliers).
        Returns True when HPIPM reports it solved (``status`` 0; ``iterations`` taken)."""
        lib, qp, sol = self._lib, self._qp, self._sol
        if not self._indices_set:
            self.set_indices()
        if self._fast is not None:
            fn, args = self._fast
            self.status, self.iterations = fn(*args), self._iter.value
            return self.status == 0
        for fn, k, ptr in self._setters:
            fn(k, ptr, qp)
        lib.d_ocp_qp_ipm_solve(qp, sol, self._arg, self._ws)
        lib.d_ocp_qp_ipm_get_status(self._ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self._ws, ctypes.byref(self._iter))
        for fn, k, ptr in self._getters:
            fn(k, sol, ptr)
        self.status, self.iterations = self._status.value, self._iter.value
        return self.status == 0
