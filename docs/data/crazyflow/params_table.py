"""The parameter table of docs/crazyflow.md, read from crazyflow's own model tables."""
import numpy as np
from crazyflow.dynamics import Dynamics, load_params
from crazyflow.drones import Drone
from crazyflow.control.transform import motor_force2rotor_vel
print("| model | m [kg] | diag J [1e-6 kg m²] | thrust per motor [N] | max total [N] (/ m g) | L [m] | prop inertia [kg m²] | rotor rise a [1/s] / fall d [1/(s·RPM)] | hover RPM | τ at hover, rise / fall [s] | drag diag [N s/m] |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for d in ("cf2x_L250","cf2x_P250","cf2x_T350","cf21B_500"):
    p = load_params(Dynamics.first_principles, Drone(d))
    m=float(p["mass"]); J=np.diag(np.asarray(p["J"]))*1e6; tmin=float(p["thrust_min"]); tmax=float(p["thrust_max"])
    c=np.asarray(p["rotor_dyn_coef"],float); k=np.asarray(p["rpm2thrust"],float)
    hover=float(motor_force2rotor_vel(np.array([m*9.81/4]), k)[0])
    rise = c[0] + 2*c[1]*hover; fall = c[2] + 2*c[3]*hover   # linearized d(rpm_dot)/d(rpm) at hover
    drag=np.diag(np.asarray(p["drag_matrix"],float))
    print(f"| {d} | {m:.4f} | {J[0]:.1f}, {J[1]:.1f}, {J[2]:.1f} | {tmin:.4f} – {tmax:.3f} | {4*tmax:.2f} ({4*tmax/(m*9.81):.2f}) | {float(p['L']):.4f} | {float(p['prop_inertia']):.3g} | {c[0]:.3g} + {c[1]:.2g}·2ω / {c[2]:.3g} + {c[3]:.2g}·2ω | {hover:.0f} | {1/rise:.3f} / {1/fall:.3f} | {drag[0]:.4f}, {drag[1]:.4f}, {drag[2]:.4f} |")
