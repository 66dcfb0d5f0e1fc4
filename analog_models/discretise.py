"""Exact zero-order-hold discretisation of linear time-invariant models, batched.

A continuous model ``x' = A x + B u`` whose input ``u`` is held constant over each sample
interval of length ``dt`` (zero-order hold) is advanced *exactly* by

    x[k+1] = Ad x[k] + Bd u[k],   Ad = exp(A dt),   Bd = int_0^dt exp(A s) ds B,

and both matrices come from one matrix exponential of the augmented matrix (Van Loan's trick)::

    expm([[A, B], [0, 0]] * dt) = [[Ad, Bd], [0, I]].

``C`` and ``D`` are unchanged by a zero-order hold. Everything here accepts a leading batch axis
(any number of leading axes, broadcast between ``A`` and ``B``), so that, for instance, 4096
controller candidates are discretised in one call.

:func:`expm` is a vectorised Pade(13) scaling-and-squaring matrix exponential (Higham 2005,
the algorithm behind :func:`scipy.linalg.expm`, without the lower-degree shortcuts). It exists
because :func:`scipy.linalg.expm` loops over a stack in Python: for 4096 3x3 matrices it takes
about 1 s, this one about 10 ms. Tests check it against :func:`scipy.linalg.expm`.

Input dead time (``x' = A x + B u(t - tau)``) with a zero-order-held ``u`` is also discretised
exactly (:func:`zoh_input_delay`, the modified z-transform): with ``tau = m dt + delta`` and
``0 <= delta < dt`` the delayed input is ``u[k-m-1]`` on the first ``delta`` of interval ``k`` and
``u[k-m]`` on the rest, so

    x[k+1] = Ad x[k] + G0 u[k-m] + G1 u[k-m-1],
    G0 = int_0^(dt-delta) exp(A s) ds B,   G1 = exp(A (dt-delta)) int_0^delta exp(A s) ds B.

This is exact for *any* dead time as long as the input really is piecewise constant on the
sample grid (which it is in the closed loop: the controller output is updated once per step);
for a dead time that is a multiple of ``dt`` it reduces to a pure delay line of ``m`` samples
(``G1 = 0``).
"""

import math

import numpy as np

from .validation import nonnegative_number as _nonnegative, positive_number as _positive

__all__ = ["expm", "zoh", "zoh_ss", "zoh_input_delay", "split_delay"]

# Pade(13) coefficients and the theta_13 bound of Higham (2005), "The scaling and squaring
# method for the matrix exponential revisited", SIAM J. Matrix Anal. Appl. 26(4), Table 2.1.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
           1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
           33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm(M):
    """Matrix exponential of a stack of square matrices.

    Parameters
    ----------
    M : array_like, shape (..., n, n)
        Real matrices; any leading axes are a batch.

    Returns
    -------
    numpy.ndarray, shape (..., n, n)
        ``exp(M)`` for every matrix of the stack.

    Raises
    ------
    ValueError
        If ``M`` is not a stack of square matrices or holds a non-finite entry.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"expm M must be a stack of square matrices, not shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError("expm M must be finite, not containing inf or nan")
    n = M.shape[-1]
    lead = M.shape[:-2]
    if n == 0:
        return np.zeros(M.shape)
    A = M.reshape((-1, n, n))
    norm1 = np.abs(A).sum(axis=-2).max(axis=-1)  # 1-norm of each matrix
    with np.errstate(divide="ignore"):
        s = np.where(norm1 > _THETA13, np.ceil(np.log2(norm1 / _THETA13)), 0.0)
    s = s.astype(np.int64)
    A = A * np.ldexp(1.0, -s)[:, None, None]
    eye = np.eye(n)
    b = _PADE13
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
             + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = (A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
         + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye)
    R = np.linalg.solve(V - U, V + U)
    for k in range(int(s.max(initial=0))):
        idx = np.nonzero(s > k)[0]
        if idx.size == R.shape[0]:
            R = R @ R
        else:
            Ri = R[idx]
            R[idx] = Ri @ Ri
    return R.reshape(lead + (n, n))


def _as_ab(func, A, B):
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"{func} A must be a stack of square matrices, not shape {A.shape}")
    n = A.shape[-1]
    if B.ndim < 2 or B.shape[-2] != n:
        raise ValueError(f"{func} B must have shape (..., {n}, m), not {B.shape}")
    try:
        lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    except ValueError:
        raise ValueError(f"{func} A and B batch shapes must broadcast, not "
                         f"{A.shape[:-2]} and {B.shape[:-2]}") from None
    return A, B, lead, n, B.shape[-1]


def zoh(A, B, dt):
    """Exact zero-order-hold discretisation of ``x' = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (..., n, n)
    B : array_like, shape (..., n, m)
        Leading (batch) axes of ``A`` and ``B`` broadcast against each other.
    dt : float
        Sample period in seconds, > 0.

    Returns
    -------
    Ad, Bd : numpy.ndarray, shapes (..., n, n) and (..., n, m)
        ``Ad = exp(A dt)`` and ``Bd = int_0^dt exp(A s) ds B``.

    Raises
    ------
    TypeError, ValueError
        For a non-real or non-positive ``dt`` or inconsistent shapes.
    FloatingPointError
        When the exponential fails its own identity ``A Bd = (Ad - I) B`` (a model so stiff,
        e.g. a rotor inertia of 1e-300 kg m^2, that scaling and squaring loses every digit):
        ``"zoh: exp(A dt) lost its accuracy (|A dt| = 6e+293, identity residual 1): the
        model is too stiff for dt = 0.0001 s"``.
    """
    dt = _positive("zoh", "dt", dt)
    A, B, lead, n, m = _as_ab("zoh", A, B)
    aug = np.zeros(lead + (n + m, n + m))
    aug[..., :n, :n] = A * dt
    aug[..., :n, n:] = B * dt
    E = expm(aug)
    Ad, Bd = E[..., :n, :n].copy(), E[..., :n, n:].copy()
    _check_identity(aug[..., :n, :n], aug[..., :n, n:], Ad, Bd, dt)
    return Ad, Bd


#: relative residual of ``A Bd = (Ad - I) B`` above which an exponential is refused; a correct
#: one leaves ~1e-15, one that lost its digits (underflow in the squarings) ~1
_IDENTITY_TOL = 1e-6


def _check_identity(M, N, Ad, Bd, dt):
    """``M Bd = (Ad - I) N`` (``M = A dt``, ``N = B dt``): what the Van Loan block of an exact
    exponential satisfies (``M`` commutes with its exponential), checked relative to the
    sizes of its terms. Cheap: one batched product per call."""
    n = M.shape[-1]
    if n == 0 or N.shape[-1] == 0:
        return
    size = lambda X: np.abs(X).max(axis=(-2, -1))                        # noqa: E731
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        resid = size(M @ Bd - (Ad @ N - N))
        scale = n * size(M) * size(Bd) + (n * size(Ad) + 1.0) * size(N)
        rel = np.where(scale > 0, resid / np.where(scale > 0, scale, 1.0), 0.0)
    finite = np.isfinite(Ad).all(axis=(-2, -1)) & np.isfinite(Bd).all(axis=(-2, -1))
    rel = np.where(finite & np.isfinite(rel), rel, np.inf)
    if np.all(rel <= _IDENTITY_TOL):
        return
    worst = np.unravel_index(np.argmax(rel), rel.shape)
    norm = float(np.abs(M[worst]).sum(axis=-2).max())
    raise FloatingPointError(f"zoh: exp(A dt) lost its accuracy (|A dt| = {norm:.3g}, identity "
                             f"residual {float(rel[worst]):.3g}): the model is too stiff for "
                             f"dt = {dt:g} s")


def zoh_ss(A, B, C, D, dt):
    """Zero-order-hold discretisation of a state-space model ``(A, B, C, D)``.

    Parameters
    ----------
    A, B, C, D : array_like
        Shapes (..., n, n), (..., n, m), (..., p, n), (..., p, m).
    dt : float
        Sample period in seconds.

    Returns
    -------
    Ad, Bd, Cd, Dd : numpy.ndarray
        ``Cd = C`` and ``Dd = D`` (as float arrays); see :func:`zoh` for ``Ad`` and ``Bd``.
    """
    Ad, Bd = zoh(A, B, dt)
    return Ad, Bd, np.asarray(C, dtype=float).copy(), np.asarray(D, dtype=float).copy()


def split_delay(delay, dt):
    """Split a dead time into whole samples and a remainder: ``delay = m dt + delta``.

    A remainder smaller than ``1e-9 dt`` counts as zero (and one closer than that to ``dt``
    as a whole sample), so that dead times meant as multiples of ``dt`` are treated as such.

    Returns
    -------
    m : int
    delta : float
        ``0 <= delta < dt``.
    """
    dt = _positive("split_delay", "dt", dt)
    delay = _nonnegative("split_delay", "delay", delay)
    q = delay / dt
    m = math.floor(q)
    frac = q - m
    if frac > 1 - 1e-9:
        m, frac = m + 1, 0.0
    elif frac < 1e-9:
        frac = 0.0
    return int(m), frac * dt


def zoh_input_delay(A, B, dt, delay):
    """Exact discretisation of ``x' = A x + B u(t - delay)`` with a zero-order-held ``u``.

    Parameters
    ----------
    A, B : array_like
        Shapes (..., n, n) and (..., n, m).
    dt : float
        Sample period in seconds.
    delay : float
        Input dead time in seconds, >= 0.

    Returns
    -------
    Ad : numpy.ndarray, shape (..., n, n)
    G0, G1 : numpy.ndarray, shape (..., n, m)
        ``x[k+1] = Ad x[k] + G0 u[k-m] + G1 u[k-m-1]``; ``G1`` is zero when the delay is a
        multiple of ``dt``.
    m : int
        Whole samples of delay.
    """
    dt = _positive("zoh_input_delay", "dt", dt)
    m, delta = split_delay(delay, dt)
    A, B, lead, n, mm = _as_ab("zoh_input_delay", A, B)
    if delta == 0.0:
        Ad, G0 = zoh(A, B, dt)
        return Ad, G0, np.zeros_like(G0), m
    Ah, G0 = zoh(A, B, dt - delta)           # exp(A (dt-delta)), int_0^(dt-delta)
    Adelta, Gdelta = zoh(A, B, delta)         # exp(A delta), int_0^delta
    Ad = Ah @ Adelta
    G1 = Ah @ Gdelta
    return Ad, G0, G1, m
