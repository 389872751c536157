"""Tuning the controller: the genetic algorithm's evaluation of candidates on the offline
simulator (``fleet tune``)."""
