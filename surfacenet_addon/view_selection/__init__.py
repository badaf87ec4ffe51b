"""Which view pairs look at a cube: the geometric rule (geometric), the learned embedding e
(embedding), the pair weights r (weighting), early rejection (rejection), the models' file
(models), the choice for a whole job (planner) and the visibility pass (visibility)."""
