"""The display node: markers, poses and transforms of the fleet for RViz and Foxglove
(``display_node``), drawn from a pure scene model (``scene``) that the animation also uses."""
