-- Personal API tokens expire and can be revoked: a token authenticates only while
-- `revoked_ms` is null and `now < expires_ms`. Tokens issued before this migration get the
-- default lifetime (90 days) from their creation.
ALTER TABLE api_tokens ADD COLUMN expires_ms INTEGER;
ALTER TABLE api_tokens ADD COLUMN revoked_ms INTEGER;
UPDATE api_tokens SET expires_ms = created_ms + 90 * 86400000;
