"""The OCP as a CasADi NLP and the solvers of it: IPOPT (the reference), SQP, real-time
iteration, condensed SQP, and a fallback that hands a failed fast solve to the reference."""
