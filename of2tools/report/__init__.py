"""The paper report (`of2 paper`): Table I and the experiments, figures, the sweep and calibration sections."""
