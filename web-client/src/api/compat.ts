// Compile-time checks (no runtime code): what the server sends, as its
// OpenAPI document describes it (schema.d.ts), fits what the pages read
// (the hand-written types of types.ts). `npm run gen-types` then
// `npm run build` fails here when the two drift apart.
import type { components } from './schema';
import type { ErrorModel, Job, JobKind, Session, StoredModel, Tool } from './types';

type Schemas = components['schemas'];
type Assert<T extends true> = T;
type Fits<A, B> = [A] extends [B] ? true : false;

export type SessionFits = Assert<Fits<Schemas['Session'], Session>>;
export type JobFits = Assert<Fits<Schemas['Job'], Job>>;
export type ModelFits = Assert<Fits<Schemas['ModelRecord'], StoredModel>>;
export type ErrorModelFits = Assert<Fits<Schemas['ErrorModel'], ErrorModel>>;
// The tool metadata the tool page shows (a `.rom` file's maximum marker angle and NDI fields).
type ToolMeta = 'max_marker_angle_deg' | 'ndi';
export type ToolMetaFits = Assert<Fits<Pick<Schemas['ToolSpec'], ToolMeta>, Pick<Tool, ToolMeta>>>;

// The generated list of kinds (kinds.ts) is exactly the spec's `NewJob` kinds.
type SpecKind = Schemas['NewJob']['kind'];
export type KindsFit = Assert<Fits<JobKind, SpecKind>>;
export type KindsComplete = Assert<Fits<SpecKind, JobKind>>;
