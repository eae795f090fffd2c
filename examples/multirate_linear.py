"""The multirate step's invariant law in the linear case, exactly (docs/multirate.md, "The linear case").

For the energy ½xᵀHx, a slip mobility S and a fluid mobility M (over Δt), both constant, one step of
:class:`sibm.integrator.MultirateStepper`'s algebra is an affine map of (x, 𝒩₀) and fresh normals:
n/2 slip substeps x ← x − δt S H x + √(2k_BT δt S)(𝒩_j + 𝒩_{j+1})/2, the fluid part, n/2 more
substeps, and 𝒩_n carried to the next step. Its stationary covariance C solves a discrete Lyapunov
equation; the Gibbs law needs C = k_BT H⁻¹, i.e. every eigenvalue of H^½ C H^½ / k_BT equal to 1.
The fluid part is either the explicit one, Δx = Δt M F + √(2k_BT Δt M) η, or the midpoint solve
(I + ½ Δt M H) Δx = Δt M F + √(2k_BT Δt M) η, with F = −H x̄ for a force point x̄: the substeps'
mean x̄ = mean(x_0 … x_{n/2−1}) (the "mean" force) or x̄ = x_{n/2} (the "midpoint" force).

Run: ``python examples/multirate_linear.py`` (a second): the largest |eig − 1| for a 3-mode model with
isotropic-like (full) and normal-like (one direction without slip) S, at Δt from 0.001 to 1.
"""

import argparse

import numpy as np
import scipy.linalg


def _sqrt_psd(A):
    w, V = np.linalg.eigh(A)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def step_map(H, S, M, dt, n, fluid_solve=True, force="midpoint", kT=1.0):
    """(A, B): one step maps z = (x, 𝒩₀) to A z + B w, w the step's fresh standard normals."""
    d = H.shape[0]
    width = d * (n + 3)  # coefficients on [x, 𝒩_0, 𝒩_1 … 𝒩_n, η]

    def unit(block):
        E = np.zeros((d, width))
        E[:, block * d:(block + 1) * d] = np.eye(d)
        return E

    delta = dt / n
    slip_noise = _sqrt_psd(2 * kT * delta * S)

    def substep(x, j):
        return x - delta * S @ H @ x + slip_noise @ (0.5 * (unit(1 + j) + unit(2 + j)))

    x, visited = unit(0), []
    for j in range(n // 2):
        visited.append(x)
        x = substep(x, j)
    F = -H @ (sum(visited) / len(visited) if force == "mean" else x)
    rhs = dt * M @ F + _sqrt_psd(2 * kT * dt * M) @ unit(n + 2)
    x = x + (np.linalg.solve(np.eye(d) + 0.5 * dt * M @ H, rhs) if fluid_solve else rhs)
    for j in range(n // 2, n):
        x = substep(x, j)
    Z = np.vstack([x, unit(1 + n)])
    return Z[:, :2 * d], Z[:, 2 * d:]


def gibbs_error(H, S, M, dt, n, **options):
    """max |eig(H^½ C H^½)/k_BT − 1| of the stationary covariance C of x (inf if the map is unstable)."""
    A, B = step_map(H, S, M, dt, n, **options)
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1:
        return np.inf
    d = H.shape[0]
    C = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)[:d, :d] / options.get("kT", 1.0)
    root = _sqrt_psd(H)
    return float(np.max(np.abs(np.linalg.eigvalsh(root @ C @ root) - 1)))


def substeps(H, S, dt):
    """The smallest even n with δt μ ≤ 1, μ the fastest slip rate (:func:`sibm.integrator.multirate_slip_substeps`'s
    rule for isotropic slip)."""
    mu = float(np.max(np.linalg.eigvals(S @ H).real))
    return max(2, 2 * int(np.ceil(dt * mu / 2)))


def model(normal: bool, seed: int = 1):
    """A 3-mode model: H with rates 1, 30, 3000; a strong slip S (one null direction if ``normal``);
    a weak fluid M, in three unrelated bases."""
    rng = np.random.default_rng(seed)
    basis = [np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(3)]
    H = basis[0] @ np.diag([1.0, 30.0, 3000.0]) @ basis[0].T
    S = basis[1] @ np.diag([0.0 if normal else 0.05, 0.3, 1.0]) @ basis[1].T
    M = basis[2] @ np.diag([0.002, 0.005, 0.01]) @ basis[2].T
    return H, S, M


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    print("| slip | fluid part | force | " + " | ".join(f"Δt = {dt:g}" for dt in (0.001, 0.01, 0.1, 1.0)) + " |")
    print("|---|---|---|---|---|---|---|")
    for normal in (False, True):
        H, S, M = model(normal, args.seed)
        for fluid_solve in (False, True):
            for force in ("mean", "midpoint"):
                errors = [gibbs_error(H, S, M, dt, substeps(H, S, dt), fluid_solve=fluid_solve, force=force)
                          for dt in (0.001, 0.01, 0.1, 1.0)]
                print(f"| {'normal-like' if normal else 'full'} | {'solve' if fluid_solve else 'explicit'} | {force} | "
                      + " | ".join(f"{e:.1e}" for e in errors) + " |")


if __name__ == "__main__":
    main()
