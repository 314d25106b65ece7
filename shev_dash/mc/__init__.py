"""Measurement and calibration, as ControlDesk, INCA and CANape do them: the signals a user can
see (`signals`), calculated signals and trigger conditions (`expressions`), layouts of the
instrument panel (`layouts`), the triggered recorder (`captures`), named parameter sets and their
DCM exchange (`datasets`, `dcm`) and the log of every calibration change. The service and the
front ends call these; nothing here runs in the paced loop."""
