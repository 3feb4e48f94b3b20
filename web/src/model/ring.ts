// Fixed-capacity ring buffers for streaming plots. Memory is allocated once (Float64Array per
// channel), so a page left open for hours does not grow; `view` copies the ordered window into
// preallocated arrays for uPlot (which needs plain ordered columns).

export class RingSeries {
  readonly capacity: number;
  readonly channels: number;
  private readonly t: Float64Array;
  private readonly ys: Float64Array[];
  private head = 0; // next write index
  private len = 0;
  // output columns reused by view(): length = capacity, sliced with subarray
  private readonly outT: Float64Array;
  private readonly outY: Float64Array[];
  /** Bumped on every push, so a renderer can skip frames with no new data. */
  version = 0;

  constructor(capacity: number, channels: number) {
    if (!Number.isInteger(capacity) || capacity < 2) throw new RangeError("capacity must be an integer ≥ 2");
    if (!Number.isInteger(channels) || channels < 1) throw new RangeError("channels must be an integer ≥ 1");
    this.capacity = capacity;
    this.channels = channels;
    this.t = new Float64Array(capacity);
    this.ys = Array.from({ length: channels }, () => new Float64Array(capacity));
    this.outT = new Float64Array(capacity);
    this.outY = Array.from({ length: channels }, () => new Float64Array(capacity));
  }

  get length(): number { return this.len; }

  /** Append one sample; `values[i]` goes to channel i (missing → NaN, drawn as a gap). */
  push(t: number, values: ArrayLike<number>): void {
    this.t[this.head] = t;
    for (let c = 0; c < this.channels; c++) {
      const row = this.ys[c] as Float64Array;
      row[this.head] = c < values.length ? (values[c] as number) : NaN;
    }
    this.head = (this.head + 1) % this.capacity;
    if (this.len < this.capacity) this.len++;
    this.version++;
  }

  /** Latest time, or NaN when empty. */
  lastTime(): number {
    return this.len === 0 ? NaN : (this.t[(this.head - 1 + this.capacity) % this.capacity] as number);
  }

  /** Latest value of channel c, or NaN when empty. */
  last(c: number): number {
    return this.len === 0 ? NaN : ((this.ys[c] as Float64Array)[(this.head - 1 + this.capacity) % this.capacity] as number);
  }

  clear(): void {
    this.head = 0;
    this.len = 0;
    this.version++;
  }

  /** Oldest-first columns [t, y0, y1, …], views into reused buffers (valid until the next call). */
  view(): Float64Array[] {
    const start = (this.head - this.len + this.capacity) % this.capacity;
    copyOrdered(this.t, this.outT, start, this.len);
    for (let c = 0; c < this.channels; c++) copyOrdered(this.ys[c] as Float64Array, this.outY[c] as Float64Array, start, this.len);
    return [this.outT.subarray(0, this.len), ...this.outY.map((y) => y.subarray(0, this.len))];
  }
}

function copyOrdered(src: Float64Array, dst: Float64Array, start: number, len: number): void {
  const first = Math.min(len, src.length - start);
  dst.set(src.subarray(start, start + first), 0);
  if (first < len) dst.set(src.subarray(0, len - first), first);
}
