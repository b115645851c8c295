CREATE TABLE plans (
	pk SERIAL NOT NULL, 
	id VARCHAR(32) NOT NULL, 
	created_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	method VARCHAR(16) NOT NULL, 
	request JSON NOT NULL, 
	result JSON NOT NULL, 
	PRIMARY KEY (pk)
);
CREATE UNIQUE INDEX ix_plans_id ON plans (id);
CREATE TABLE sessions (
	pk SERIAL NOT NULL, 
	id VARCHAR(32) NOT NULL, 
	created_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	config JSON NOT NULL, 
	slots INTEGER NOT NULL, 
	status VARCHAR(16) NOT NULL, 
	ended_at TIMESTAMP WITH TIME ZONE, 
	PRIMARY KEY (pk)
);
CREATE UNIQUE INDEX ix_sessions_id ON sessions (id);
CREATE TABLE uploads (
	pk SERIAL NOT NULL, 
	id VARCHAR(32) NOT NULL, 
	created_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	vehicle VARCHAR(64) NOT NULL, 
	plan_id VARCHAR(32) NOT NULL, 
	outcome VARCHAR(32) NOT NULL, 
	origin JSON NOT NULL, 
	report JSON NOT NULL, 
	PRIMARY KEY (pk)
);
CREATE INDEX ix_uploads_vehicle ON uploads (vehicle);
CREATE UNIQUE INDEX ix_uploads_id ON uploads (id);
CREATE TABLE vehicle_claims (
	vehicle VARCHAR(64) NOT NULL, 
	session_id VARCHAR(32) NOT NULL, 
	flight_id VARCHAR(32) NOT NULL, 
	owner VARCHAR(64) NOT NULL, 
	epoch INTEGER NOT NULL, 
	claimed_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	renewed_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	PRIMARY KEY (vehicle), 
	UNIQUE (flight_id)
);
CREATE TABLE flights (
	pk SERIAL NOT NULL, 
	id VARCHAR(32) NOT NULL, 
	session_pk INTEGER NOT NULL, 
	session_id VARCHAR(32) NOT NULL, 
	vehicle VARCHAR(64) NOT NULL, 
	created_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	updated_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	ended_at TIMESTAMP WITH TIME ZONE, 
	state VARCHAR(16) NOT NULL, 
	request JSON NOT NULL, 
	snapshot JSON, 
	view JSON NOT NULL, 
	abort_action VARCHAR(8), 
	PRIMARY KEY (pk), 
	FOREIGN KEY(session_pk) REFERENCES sessions (pk) ON DELETE CASCADE
);
CREATE INDEX ix_flights_session_id ON flights (session_id);
CREATE UNIQUE INDEX ix_flights_id ON flights (id);
CREATE INDEX ix_flights_session_pk ON flights (session_pk);
CREATE INDEX ix_flights_state ON flights (state);
CREATE INDEX ix_flights_vehicle ON flights (vehicle);
CREATE TABLE session_slots (
	pk SERIAL NOT NULL, 
	session_pk INTEGER NOT NULL, 
	slot INTEGER NOT NULL, 
	body_sha256 VARCHAR(64) NOT NULL, 
	body JSON NOT NULL, 
	breaking_point_m JSON NOT NULL, 
	power_w JSON NOT NULL, 
	rates_bps_hz JSON NOT NULL, 
	slot_rate_bps_hz FLOAT NOT NULL, 
	total_rate_bps_hz FLOAT NOT NULL, 
	end_miss_m FLOAT NOT NULL, 
	decided_at TIMESTAMP WITH TIME ZONE NOT NULL, 
	PRIMARY KEY (pk), 
	CONSTRAINT uq_session_slot UNIQUE (session_pk, slot), 
	FOREIGN KEY(session_pk) REFERENCES sessions (pk) ON DELETE CASCADE
);
CREATE INDEX ix_session_slots_session_pk ON session_slots (session_pk);
