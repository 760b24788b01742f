within QuadrotorQPID;
model RigidBodyPlant
  "Quadrotor with the full Euler-Lagrange rotational model, Eq. (5)-(14): J(eta) eta_dd = tau - C(eta, eta_dot) eta_dot"
  extends PlantBase;
protected
  Real sph "sin(phi)";
  Real cph "cos(phi)";
  Real sth "sin(theta)";
  Real cth "cos(theta)";
  Real dI(unit="kg.m2") "Iyy - Izz";
  // Partial derivatives dJ/dphi (Jph..) and dJ/dtheta (Jth..) of J = W^T I W, Eq. (6)
  Real Jph22;
  Real Jph23;
  Real Jph33;
  Real Jth13;
  Real Jth23;
  Real Jth33;
  // Entries of dJ/dt
  Real Jd13;
  Real Jd22;
  Real Jd23;
  Real Jd33;
  // b = tau - C(eta, eta_dot) eta_dot, Eq. (13): C eta_dot = Jdot eta_dot - 1/2 grad(eta_dot^T J eta_dot)
  Real b1(unit="N.m");
  Real b2(unit="N.m");
  Real b3(unit="N.m");
  // w = I^-1 W^-T b
  Real w1;
  Real w2;
  Real w3;
equation
  sph = sin(phi);
  cph = cos(phi);
  sth = sin(theta);
  cth = cos(theta);
  dI = Iyy - Izz;
  Jph22 = -dI*2*sph*cph;
  Jph23 = dI*(cph*cph - sph*sph)*cth;
  Jph33 = dI*2*sph*cph*cth*cth;
  Jth13 = -Ixx*cth;
  Jth23 = -dI*sph*cph*sth;
  Jth33 = 2*sth*cth*(Ixx - Iyy*sph*sph - Izz*cph*cph);
  Jd13 = Jth13*theta_dot;
  Jd22 = Jph22*phi_dot;
  Jd23 = Jph23*phi_dot + Jth23*theta_dot;
  Jd33 = Jph33*phi_dot + Jth33*theta_dot;
  b1 = tp - Jd13*psi_dot
       + 0.5*(Jph22*theta_dot*theta_dot + 2*Jph23*theta_dot*psi_dot + Jph33*psi_dot*psi_dot);
  b2 = tt - (Jd22*theta_dot + Jd23*psi_dot)
       + 0.5*(2*Jth13*phi_dot*psi_dot + 2*Jth23*theta_dot*psi_dot + Jth33*psi_dot*psi_dot);
  b3 = ts - (Jd13*phi_dot + Jd23*theta_dot + Jd33*psi_dot);
  // J^-1 b = W^-1 I^-1 W^-T b with the closed-form W^-1 =
  // [1, sph*tan(theta), cph*tan(theta); 0, cph, -sph; 0, sph/cth, cph/cth]
  w1 = b1/Ixx;
  w2 = (sph*sth/cth*b1 + cph*b2 + sph/cth*b3)/Iyy;
  w3 = (cph*sth/cth*b1 - sph*b2 + cph/cth*b3)/Izz;
  der(phi_dot) = w1 + sph*sth/cth*w2 + cph*sth/cth*w3;
  der(theta_dot) = cph*w2 - sph*w3;
  der(psi_dot) = (sph*w2 + cph*w3)/cth;
  annotation (Documentation(info="<html>
<p>The rotational part of Eq. (5)-(14) with J(eta) = W(eta)^T diag(Ixx, Iyy, Izz) W(eta)
(ZYX Euler angles), the same right-hand side as
<code>fmu_qpid.dynamics.rhs_rigid_body</code>; the translational part is Eq. (17).
J is singular at cos(theta) = 0.</p>
</html>"));
end RigidBodyPlant;
