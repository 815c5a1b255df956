// The local body warp (docs/design.md §3, Azmandian et al. 2016, with the offset carried over from one
// redirection to the next), computed from `plan` so that the rendered hand never waits for the
// network: the C# twin of clients/local_warp.py. It follows the server's own warp for this user
// (server/session/machine.py: _start_redirection, _finish_reset, _grab, _put), so that its offset
// equals the server's `offset` for the same pose. Double precision; the warp works on x, y (the
// table plane); offsets have z = 0.
using System;

namespace Pihr
{
    /// <summary>
    /// One redirection: the real hand starts at <see cref="Origin"/> carrying <see cref="OriginOffset"/>
    /// (virtual − real, O0) and must end at the pair (<see cref="RealTarget"/> P1,
    /// <see cref="VirtualTarget"/> V1), offset O1 = V1 − P1. For the real hand H:
    /// α = |H − O| / (|H − O| + |H − P1|) clamped to [0, 1], α = 1 on the target, and
    /// offset = (1 − α)·O0 + α·O1. In HaRT's terms: the warp origin is <see cref="Origin"/>, the
    /// redirection target's real and virtual positions are P1 and V1.
    /// </summary>
    public sealed class Redirection
    {
        public readonly Vec3 Origin;
        public readonly Vec3 OriginOffset;
        public readonly Vec3 RealTarget;
        public readonly Vec3 VirtualTarget;

        public Redirection(Vec3 origin, Vec3 originOffset, Vec3 realTarget, Vec3 virtualTarget)
        {
            Origin = origin.XY;
            OriginOffset = originOffset.XY;
            RealTarget = realTarget.XY;
            VirtualTarget = virtualTarget.XY;
        }

        /// <summary>From the pair (real0, virtual0) to the pair (real1, virtual1).</summary>
        public static Redirection Between(Vec3 real0, Vec3 virtual0, Vec3 real1, Vec3 virtual1)
        {
            return new Redirection(real0, virtual0 - real0, real1, virtual1);
        }

        /// <summary>O1 = V1 − P1.</summary>
        public Vec3 TargetOffset { get { return (VirtualTarget - RealTarget).XY; } }

        /// <summary>α for the real hand at <paramref name="hand"/> (x, y).</summary>
        public double Progress(Vec3 hand)
        {
            double dO = Vec3.DistanceXY(hand, Origin);
            double dT = Vec3.DistanceXY(hand, RealTarget);
            double total = dO + dT;
            if (dT == 0.0 || total <= 0.0)
                return 1.0;
            double a = dO / total;
            return a < 0.0 ? 0.0 : (a > 1.0 ? 1.0 : a);
        }

        /// <summary>The offset (virtual − real, z = 0) for the real hand at <paramref name="hand"/>.</summary>
        public Vec3 OffsetAt(Vec3 hand)
        {
            double a = Progress(hand);
            Vec3 t = TargetOffset;
            return new Vec3((1.0 - a) * OriginOffset.X + a * t.X, (1.0 - a) * OriginOffset.Y + a * t.Y, 0.0);
        }
    }

    /// <summary>Where this user's redirection stands, as the local warp sees it.</summary>
    public enum WarpStage
    {
        /// <summary>No redirection yet: the carried offset (zero at the start).</summary>
        None,
        /// <summary>The plan needs a reset: warping towards (reset point, reset point), the offset unwinding to zero.</summary>
        ToReset,
        /// <summary>Warping to the plan's (physical target, virtual target).</summary>
        ToTarget,
        /// <summary>The prop is held (free mode, or until the place plan arrives): offset object − prop.</summary>
        Holding,
        /// <summary>The prop is down: offset virtual target − where the prop really stands.</summary>
        Placed
    }

    /// <summary>
    /// The body warp of one user, driven by the server's frames (<see cref="ApplyPlan"/>,
    /// <see cref="ApplyResetClear"/>, <see cref="ApplyState"/>) and, so as not to wait for the
    /// network, by the client's own events (<see cref="Grabbed"/>, <see cref="Placed"/>,
    /// <see cref="ResetDone"/>). The server's confirmation of a local event changes nothing. Ask
    /// <see cref="Offset"/> every frame.
    /// </summary>
    /// <remarks>
    /// What the server does, and so this class:
    /// <list type="bullet">
    /// <item>A plan's warp runs from (warp_origin_real, warp_origin_virtual) to (physical_target,
    /// virtual_target). With reset true it first runs from that pair to (reset_point, reset_point),
    /// and after reset_clear (or the local reset) from (reset_point, reset_point) to the targets.
    /// A plan sent again on reconnection carries the warp under way then, so a client restarted
    /// mid-move is exact too.</item>
    /// <item>Between plans (holding; placed, returning, idle) the carried offset holds: the
    /// state's users[me].hand_virtual − hand_real says it exactly; the client's own grabbed
    /// (virtual − physical target of the pick plan: object − prop) and placed (virtual target −
    /// where the prop stands) say it at once.</item>
    /// <item>From a server without warp_origin_real/virtual, the warp starts at (origin_real,
    /// origin_virtual): exact for a pick plan, within the 2 cm grab radius for a place plan or a
    /// plan sent again.</item>
    /// </list>
    /// </remarks>
    public sealed class BodyWarp
    {
        private PlanMessage _plan;
        private Redirection _active;
        private Vec3 _carried = Vec3.Zero;

        public WarpStage Stage { get; private set; }

        /// <summary>The plan being carried out (or the last one).</summary>
        public PlanMessage Plan { get { return _plan; } }

        /// <summary>The redirection under way (null while holding, placed, or before any plan).</summary>
        public Redirection Active { get { return _active; } }

        /// <summary>The offset while no redirection runs.</summary>
        public Vec3 CarriedOffset { get { return _carried; } }

        public bool ResetPending { get { return Stage == WarpStage.ToReset; } }

        /// <summary>The real target the hand goes to now: the reset point while a reset is
        /// pending, else the plan's physical target (null without a redirection).</summary>
        public Vec3? CurrentRealTarget { get { return _active == null ? (Vec3?)null : _active.RealTarget; } }

        /// <summary>
        /// The virtual object in this user's hand, by its scene id: the pick plan's object from the
        /// grab (<see cref="WarpStage.Holding"/>), the place plan's while that plan runs (its reset
        /// included); null before the grab and from the placement on. A scene moves that object with
        /// the virtual hand (the server's <c>state</c> moves it only once it is placed, to the place
        /// plan's virtual target).
        /// </summary>
        public string CarriedObject
        {
            get
            {
                if (_plan == null)
                    return null;
                if (Stage == WarpStage.Holding)
                    return _plan.IsPick ? _plan.Object : null;  // a place plan here is a move before's
                bool placing = !_plan.IsPick && (Stage == WarpStage.ToReset || Stage == WarpStage.ToTarget);
                return placing ? _plan.Object : null;
            }
        }

        /// <summary>Offset (virtual − real, z = 0) for the real hand at <paramref name="hand"/> (table frame).</summary>
        public Vec3 Offset(Vec3 hand)
        {
            return _active != null ? _active.OffsetAt(hand) : _carried;
        }

        /// <summary>Where to render the hand: real hand + <see cref="Offset"/>.</summary>
        public Vec3 VirtualHand(Vec3 hand)
        {
            return hand + Offset(hand);
        }

        /// <summary>Back to the start: no plan, no offset.</summary>
        public void Clear()
        {
            _plan = null;
            _active = null;
            _carried = Vec3.Zero;
            Stage = WarpStage.None;
        }

        /// <summary>
        /// A plan from the server: its warp starts now. Returns true when it is the plan under way
        /// sent again (on reconnection; see <see cref="PlanMessage.SameRedirection"/>).
        /// </summary>
        public bool ApplyPlan(PlanMessage p)
        {
            if (p == null) throw new ArgumentNullException("p");
            bool again = p.SameRedirection(_plan);
            _plan = p;
            Vec3 real0 = p.WarpOriginReal.HasValue ? p.WarpOriginReal.Value : p.OriginReal;
            Vec3 virtual0 = p.WarpOriginVirtual.HasValue ? p.WarpOriginVirtual.Value : p.OriginVirtual;
            if (p.Reset)
            {
                _active = Redirection.Between(real0, virtual0, p.ResetPoint, p.ResetPoint);
                Stage = WarpStage.ToReset;
            }
            else
            {
                _active = Redirection.Between(real0, virtual0, p.PhysicalTarget, p.VirtualTarget);
                Stage = WarpStage.ToTarget;
            }
            return again;
        }

        /// <summary>The server saw the reset done (reset_clear).</summary>
        public void ApplyResetClear()
        {
            ResetDone();
        }

        /// <summary>The hand touched the reset point (locally seen, or reset_clear): from
        /// (reset, reset) to the targets, zero offset at the reset point.</summary>
        public void ResetDone()
        {
            if (Stage != WarpStage.ToReset)
                return;
            _active = Redirection.Between(_plan.ResetPoint, _plan.ResetPoint, _plan.PhysicalTarget, _plan.VirtualTarget);
            Stage = WarpStage.ToTarget;
        }

        /// <summary>The hand holds the prop of the pick plan: offset object − prop from now on.</summary>
        public void Grabbed()
        {
            if (_plan == null || !_plan.IsPick || Stage != WarpStage.ToTarget)
                return;
            Carry((_plan.VirtualTarget - _plan.PhysicalTarget).XY, WarpStage.Holding);
        }

        /// <summary>The prop of the place plan is down (at <paramref name="position"/>, or at the
        /// physical target when null): offset virtual target − position from now on.</summary>
        public void Placed(Vec3? position = null)
        {
            if (_plan == null || _plan.IsPick || Stage != WarpStage.ToTarget)
                return;
            Carry((_plan.VirtualTarget - (position.HasValue ? position.Value : _plan.PhysicalTarget)).XY, WarpStage.Placed);
        }

        /// <summary>A state from the server: while no warp runs for this user (holding, returning,
        /// idle: a grab or a placement done, seen from the pose or said by the client), the
        /// carried offset is its virtual hand − real hand. Other phases: the plan says it all.</summary>
        public void ApplyState(StateMessage state, string user)
        {
            UserStatus me;
            if (state == null || !state.Users.TryGetValue(user, out me) || !me.HandReal.HasValue || !me.HandVirtual.HasValue)
                return;
            WarpStage stage;
            switch (me.Phase)
            {
                case "holding": stage = WarpStage.Holding; break;
                case "returning": stage = WarpStage.Placed; break;
                case "idle": stage = _plan == null ? WarpStage.None : WarpStage.Placed; break;
                default: return;
            }
            Carry((me.HandVirtual.Value - me.HandReal.Value).XY, stage);
        }

        private void Carry(Vec3 carried, WarpStage stage)
        {
            _carried = carried;
            _active = null;
            Stage = stage;
        }
    }
}
