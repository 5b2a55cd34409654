"""From measurements to the plant section: system identification, model
reduction and checks (thesis ch. 3, §6.1-6.3), and the PZT bimorph calculator
(§6.2, Eq. 60-61)."""
