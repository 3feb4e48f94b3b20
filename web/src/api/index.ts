export * from "./http";
export * from "./types";
export * from "./pending";
export * from "./rest";
export * from "./live";
