within QuadrotorQPID;
model RotorInputPlant
  "PaperPlant behind the rotor mixer: rotor speeds in rev/min in, positions and angles in degrees out, under other names"

  // Table 1 parameters are plant's: plant.mass, plant.Ixx, ..., plant.k_thrust, plant.c_drag
  // (not re-declared here: pymoca 0.12 resolves a modifier such as plant(mass=mass)
  // in the component's own scope, so it would bind plant.mass to itself).

  // Initial state, in this model's units
  parameter Real pos_x_start(unit="m") = 0 "Initial pos_x";
  parameter Real pos_y_start(unit="m") = 0 "Initial pos_y";
  parameter Real altitude_start(unit="m") = 0 "Initial altitude";
  parameter Real vel_x_start(unit="m/s") = 0 "Initial vel_x";
  parameter Real vel_y_start(unit="m/s") = 0 "Initial vel_y";
  parameter Real climb_rate_start(unit="m/s") = 0 "Initial climb rate";
  parameter Real roll_deg_start(unit="deg") = 0 "Initial roll angle";
  parameter Real pitch_deg_start(unit="deg") = 0 "Initial pitch angle";
  parameter Real yaw_deg_start(unit="deg") = 0 "Initial yaw angle";
  parameter Real roll_rate_deg_start(unit="deg/s") = 0 "Initial roll rate";
  parameter Real pitch_rate_deg_start(unit="deg/s") = 0 "Initial pitch rate";
  parameter Real yaw_rate_deg_start(unit="deg/s") = 0 "Initial yaw rate";

  // Rotor speeds, quad X, PX4 numbering (fmu_qpid.dynamics.mixing_matrix):
  // 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
  input Real rotor1_speed(unit="rev/min", start=0) "Rotor 1 (front-right, CCW) speed";
  input Real rotor2_speed(unit="rev/min", start=0) "Rotor 2 (rear-left, CCW) speed";
  input Real rotor3_speed(unit="rev/min", start=0) "Rotor 3 (front-left, CW) speed";
  input Real rotor4_speed(unit="rev/min", start=0) "Rotor 4 (rear-right, CW) speed";

  // External disturbances (PaperPlant's d_tau_phi, d_tau_theta, d_a_z, d_tau_psi)
  input Real ext_roll_torque(unit="N.m", start=0) "External roll torque";
  input Real ext_pitch_torque(unit="N.m", start=0) "External pitch torque";
  input Real ext_up_accel(unit="m/s2", start=0) "External vertical acceleration";
  input Real ext_yaw_torque(unit="N.m", start=0) "External yaw torque";

  output Real pos_x(unit="m") "Position x (forward)";
  output Real pos_y(unit="m") "Position y (left)";
  output Real altitude(unit="m") "Altitude (up)";
  output Real vel_x(unit="m/s") "Velocity along x";
  output Real vel_y(unit="m/s") "Velocity along y";
  output Real climb_rate(unit="m/s") "Vertical velocity (up)";
  output Real roll_deg(unit="deg") "Roll angle (ZYX Euler)";
  output Real pitch_deg(unit="deg") "Pitch angle (ZYX Euler)";
  output Real yaw_deg(unit="deg") "Yaw angle (ZYX Euler)";
  output Real roll_rate_deg(unit="deg/s") "Roll angle rate";
  output Real pitch_rate_deg(unit="deg/s") "Pitch angle rate";
  output Real yaw_rate_deg(unit="deg/s") "Yaw angle rate";

  PaperPlant plant(
    x_start=pos_x_start, y_start=pos_y_start, z_start=altitude_start,
    vx_start=vel_x_start, vy_start=vel_y_start, vz_start=climb_rate_start,
    phi_start=roll_deg_start/deg_per_rad, theta_start=pitch_deg_start/deg_per_rad,
    psi_start=yaw_deg_start/deg_per_rad, phi_dot_start=roll_rate_deg_start/deg_per_rad,
    theta_dot_start=pitch_rate_deg_start/deg_per_rad, psi_dot_start=yaw_rate_deg_start/deg_per_rad)
    "The plant in SI units (its parameters plant.mass, plant.Ixx, ... are this model's)";

protected
  constant Real deg_per_rad = 180/3.14159265358979323846;
  Real w1sq(unit="rev2/min2") "rotor1_speed^2";
  Real w2sq(unit="rev2/min2") "rotor2_speed^2";
  Real w3sq(unit="rev2/min2") "rotor3_speed^2";
  Real w4sq(unit="rev2/min2") "rotor4_speed^2";

equation
  w1sq = rotor1_speed*rotor1_speed;
  w2sq = rotor2_speed*rotor2_speed;
  w3sq = rotor3_speed*rotor3_speed;
  w4sq = rotor4_speed*rotor4_speed;
  // mixing_matrix: (u1, tau_phi, tau_theta, tau_psi) = M omega^2
  plant.u1 = plant.k_thrust*(w1sq + w2sq + w3sq + w4sq);
  plant.tau_phi = plant.k_thrust*plant.L_roll*(-w1sq + w2sq + w3sq - w4sq);
  plant.tau_theta = plant.k_thrust*plant.L_pitch*(-w1sq + w2sq - w3sq + w4sq);
  plant.tau_psi = plant.c_drag*(-w1sq - w2sq + w3sq + w4sq);
  plant.d_tau_phi = ext_roll_torque;
  plant.d_tau_theta = ext_pitch_torque;
  plant.d_a_z = ext_up_accel;
  plant.d_tau_psi = ext_yaw_torque;

  pos_x = plant.x;
  pos_y = plant.y;
  altitude = plant.z;
  vel_x = plant.vx;
  vel_y = plant.vy;
  climb_rate = plant.vz;
  roll_deg = plant.phi*deg_per_rad;
  pitch_deg = plant.theta*deg_per_rad;
  yaw_deg = plant.psi*deg_per_rad;
  roll_rate_deg = plant.phi_dot*deg_per_rad;
  pitch_rate_deg = plant.theta_dot*deg_per_rad;
  yaw_rate_deg = plant.psi_dot*deg_per_rad;
end RotorInputPlant;
