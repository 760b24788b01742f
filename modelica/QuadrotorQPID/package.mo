package QuadrotorQPID "Quadrotor plant of Wang, Polyakov, Zheng (2022) for the implicit PID controller"
  annotation (Documentation(info="<html>
<p>Plain Modelica models (no library dependencies) of the quadrotor of
Wang, Polyakov, Zheng, <i>Quadrotor stabilization under time and space
constraints using implicit PID controller</i>, J. Franklin Inst. 359 (2022).
They mirror <code>fmu_qpid.dynamics</code> of the fmu-qpid project.</p>
<ul>
<li><b>PaperPlant</b>: Eq. (17), the model the paper simulates
(<code>rhs_paper</code>).</li>
<li><b>RigidBodyPlant</b>: the full Euler-Lagrange rotational model,
Eq. (5)-(14) (<code>rhs_rigid_body</code>).</li>
<li><b>RotorInputPlant</b>: PaperPlant behind the rotor mixer, with rotor
speeds in rev/min as inputs and angles in degrees as outputs, under other
names (a &quot;foreign&quot; plant).</li>
</ul>
<p>State order and names (sigma of the paper): x, y, vx, vy, phi, theta, z,
psi, phi_dot, theta_dot, vz, psi_dot; SI units, radians, ZYX Euler angles,
body frame x forward, y left, z up.</p>
</html>"));
end QuadrotorQPID;
