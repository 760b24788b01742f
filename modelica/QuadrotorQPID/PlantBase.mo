within QuadrotorQPID;
partial model PlantBase
  "Quadrotor states, inputs, Table 1 parameters and the translational dynamics of Eq. (17)"

  // Table 1 of the paper (names as in fmu_qpid.params.QuadrotorParams); min/max are
  // the plausibility bounds of fmu_qpid.params.PLAUSIBLE_BOUNDS (a test holds them equal)
  parameter Real g(unit="m/s2", min=0.1, max=100) = 9.8 "Gravity";
  parameter Real mass(unit="kg", min=1e-3, max=1e4) = 1.07 "Mass";
  parameter Real L_roll(unit="m", min=1e-3, max=100) = 0.2136 "Roll motor distance (lateral arm of each rotor)";
  parameter Real L_pitch(unit="m", min=1e-3, max=100) = 0.1758 "Pitch motor distance (longitudinal arm)";
  parameter Real Ixx(unit="kg.m2", min=1e-9, max=1e4) = 6.85e-3 "Roll inertia";
  parameter Real Iyy(unit="kg.m2", min=1e-9, max=1e4) = 6.62e-3 "Pitch inertia";
  parameter Real Izz(unit="kg.m2", min=1e-9, max=1e4) = 1.29e-2 "Yaw inertia";
  parameter Real k_thrust(unit="N.min2/rev2", min=1e-15, max=1) = 1.93e-8 "Thrust coefficient, f_i = k_thrust*omega_i^2 (omega in rev/min)";
  parameter Real c_drag(unit="N.m.min2/rev2", min=1e-18, max=1) = 0.26e-9 "Yaw drag coefficient, c_drag*omega_i^2 (omega in rev/min)";

  // Initial state (sigma order)
  parameter Real x_start(unit="m") = 0 "Initial x";
  parameter Real y_start(unit="m") = 0 "Initial y";
  parameter Real vx_start(unit="m/s") = 0 "Initial vx";
  parameter Real vy_start(unit="m/s") = 0 "Initial vy";
  parameter Real phi_start(unit="rad") = 0 "Initial roll angle";
  parameter Real theta_start(unit="rad") = 0 "Initial pitch angle";
  parameter Real z_start(unit="m") = 0 "Initial altitude";
  parameter Real psi_start(unit="rad") = 0 "Initial yaw angle";
  parameter Real phi_dot_start(unit="rad/s") = 0 "Initial roll rate";
  parameter Real theta_dot_start(unit="rad/s") = 0 "Initial pitch rate";
  parameter Real vz_start(unit="m/s") = 0 "Initial vertical velocity";
  parameter Real psi_dot_start(unit="rad/s") = 0 "Initial yaw rate";

  // Physical input u = (u1, tau_phi, tau_theta, tau_psi)
  input Real u1(unit="N", start=0) "Total thrust along body z";
  input Real tau_phi(unit="N.m", start=0) "Roll torque";
  input Real tau_theta(unit="N.m", start=0) "Pitch torque";
  input Real tau_psi(unit="N.m", start=0) "Yaw torque";

  // Disturbance d in units of ubar, entering as B*(ubar + d) (fmu_qpid.dynamics)
  input Real d_tau_phi(unit="N.m", start=0) "Disturbance torque added to tau_phi";
  input Real d_tau_theta(unit="N.m", start=0) "Disturbance torque added to tau_theta";
  input Real d_a_z(unit="m/s2", start=0) "Disturbance acceleration added to the vertical acceleration";
  input Real d_tau_psi(unit="N.m", start=0) "Disturbance torque added to tau_psi";

  // The 12 states, sigma order
  output Real x(unit="m", start=x_start, fixed=true) "Position x (inertial, forward)";
  output Real y(unit="m", start=y_start, fixed=true) "Position y (inertial, left)";
  output Real vx(unit="m/s", start=vx_start, fixed=true) "Velocity dx/dt";
  output Real vy(unit="m/s", start=vy_start, fixed=true) "Velocity dy/dt";
  output Real phi(unit="rad", start=phi_start, fixed=true) "Roll angle (ZYX Euler)";
  output Real theta(unit="rad", start=theta_start, fixed=true) "Pitch angle (ZYX Euler)";
  output Real z(unit="m", start=z_start, fixed=true) "Altitude (inertial z, up)";
  output Real psi(unit="rad", start=psi_start, fixed=true) "Yaw angle (ZYX Euler)";
  output Real phi_dot(unit="rad/s", start=phi_dot_start, fixed=true) "Roll rate d(phi)/dt";
  output Real theta_dot(unit="rad/s", start=theta_dot_start, fixed=true) "Pitch rate d(theta)/dt";
  output Real vz(unit="m/s", start=vz_start, fixed=true) "Vertical velocity dz/dt";
  output Real psi_dot(unit="rad/s", start=psi_dot_start, fixed=true) "Yaw rate d(psi)/dt";

protected
  // Torques including the disturbance
  Real tp(unit="N.m") "tau_phi + d_tau_phi";
  Real tt(unit="N.m") "tau_theta + d_tau_theta";
  Real ts(unit="N.m") "tau_psi + d_tau_psi";

equation
  tp = tau_phi + d_tau_phi;
  tt = tau_theta + d_tau_theta;
  ts = tau_psi + d_tau_psi;

  der(x) = vx;
  der(y) = vy;
  der(z) = vz;
  der(phi) = phi_dot;
  der(theta) = theta_dot;
  der(psi) = psi_dot;

  // Eq. (17): R_z(psi) R_y(theta) R_x(phi) e_3 u1/m - g e_3
  der(vx) = u1/mass*(cos(phi)*sin(theta)*cos(psi) + sin(phi)*sin(psi));
  der(vy) = u1/mass*(cos(phi)*sin(theta)*sin(psi) - sin(phi)*cos(psi));
  der(vz) = u1/mass*cos(phi)*cos(theta) - g + d_a_z;
end PlantBase;
