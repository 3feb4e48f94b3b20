-- Free-text detail of an audit row (JSON), for actions that carry a justification: the
-- override of a prescription approval whose counterfactual preview trips
-- (`prescription.approve.override`: the therapist's reason, the trip, the recording).
ALTER TABLE audit_log ADD COLUMN detail TEXT;
