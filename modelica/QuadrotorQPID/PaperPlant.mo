within QuadrotorQPID;
model PaperPlant
  "Quadrotor of Eq. (17), as the paper simulates it: no Coriolis term, J(eta) replaced by diag(Ixx, Iyy, Izz)"
  extends PlantBase;
equation
  der(phi_dot) = tp/Ixx;
  der(theta_dot) = tt/Iyy;
  der(psi_dot) = ts/Izz;
  annotation (Documentation(info="<html>
<p>Eq. (17) of the paper, the same right-hand side as
<code>fmu_qpid.dynamics.rhs_paper</code>:</p>
<pre>
  xdd = (u1/m)(cos(phi) sin(theta) cos(psi) + sin(phi) sin(psi))
  ydd = (u1/m)(cos(phi) sin(theta) sin(psi) - sin(phi) cos(psi))
  zdd = (u1/m) cos(phi) cos(theta) - g + d_a_z
  phi_dd   = (tau_phi + d_tau_phi)/Ixx
  theta_dd = (tau_theta + d_tau_theta)/Iyy
  psi_dd   = (tau_psi + d_tau_psi)/Izz
</pre>
</html>"));
end PaperPlant;
