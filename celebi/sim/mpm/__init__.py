"""The MLS-MPM kernels by job; `celebi.sim.kernels.MPMKernels` puts them together."""
