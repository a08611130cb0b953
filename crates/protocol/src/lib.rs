//! Wire protocol between sarmap agents and the base station: messages, validation, encodings, key expressions.
